//! Variable keys: plain ids (a g2o vertex id) or GTSAM-style symbols `x17`, `l3`.
//!
//! A symbol packs its letter in the top 8 bits and its index in the low 56 (GTSAM's
//! `Symbol` layout, so keys written by either library mean the same variable):
//! `key = (c as u64) << 56 | index`. A key whose top byte is an ASCII letter prints as a
//! symbol; every other key prints as its number.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The identifier of a variable: a plain id (`Key(17)`, as files number vertices) or a
/// symbol (`Key::symbol('x', 17)?`, printed `x17`).
///
/// ```
/// use tether::graph::Key;
///
/// let pose = Key::symbol('x', 17).unwrap();
/// assert_eq!(pose.to_string(), "x17");
/// assert_eq!(pose.symbol_parts(), Some(('x', 17)));
/// assert_eq!("x17".parse::<Key>(), Ok(pose));
/// assert_eq!(Key(17).to_string(), "17");
/// assert!(Key::symbol('é', 1).is_err());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Key(pub u64);

/// Bits of a symbol's index.
const INDEX_BITS: u32 = 56;

/// The largest index a symbol holds: `2⁵⁶ − 1`.
pub const MAX_SYMBOL_INDEX: u64 = (1 << INDEX_BITS) - 1;

/// Why a symbol key cannot be made or read.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum KeyError {
    /// A symbol's letter must be an ASCII letter (`a`–`z`, `A`–`Z`).
    #[error("a symbol key's letter must be an ASCII letter, found {0:?}")]
    Letter(char),
    /// A symbol's index must fit in 56 bits.
    #[error("a symbol key's index must be at most {MAX_SYMBOL_INDEX}, found {0}")]
    Index(u64),
    /// The text is neither a number nor a letter followed by a number.
    #[error("expected a key such as 17 or x17, found {0:?}")]
    Syntax(String),
}

impl Key {
    /// The symbol `c` + `index` (`x17`): the letter in the top 8 bits, the index below.
    pub fn symbol(c: char, index: u64) -> Result<Key, KeyError> {
        if !c.is_ascii_alphabetic() {
            return Err(KeyError::Letter(c));
        }
        if index > MAX_SYMBOL_INDEX {
            return Err(KeyError::Index(index));
        }
        Ok(Key((c as u64) << INDEX_BITS | index))
    }

    /// The letter and index of a symbol key; `None` for a plain id.
    pub fn symbol_parts(self) -> Option<(char, u64)> {
        let letter = (self.0 >> INDEX_BITS) as u8;
        letter
            .is_ascii_alphabetic()
            .then_some((letter as char, self.0 & MAX_SYMBOL_INDEX))
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.symbol_parts() {
            Some((c, index)) => write!(f, "{c}{index}"),
            None => write!(f, "{}", self.0),
        }
    }
}

impl FromStr for Key {
    type Err = KeyError;

    /// `17` (a plain id) or `x17` (a symbol).
    fn from_str(s: &str) -> Result<Key, KeyError> {
        let syntax = || KeyError::Syntax(s.to_string());
        let mut chars = s.chars();
        match chars.next() {
            Some(c) if c.is_ascii_digit() => s.parse().map(Key).map_err(|_| syntax()),
            Some(c) => {
                let rest = chars.as_str();
                if rest.is_empty() || !rest.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(syntax());
                }
                Key::symbol(c, rest.parse().map_err(|_| syntax())?)
            }
            None => Err(syntax()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symbols_round_trip_through_text_and_refuse_what_does_not_fit() {
        for (c, i) in [('x', 0), ('l', 3), ('Z', MAX_SYMBOL_INDEX)] {
            let key = Key::symbol(c, i).unwrap();
            assert_eq!(key.symbol_parts(), Some((c, i)));
            assert_eq!(key.to_string().parse::<Key>(), Ok(key));
        }
        // GTSAM's layout: Symbol('x', 1) is 0x7800000000000001.
        assert_eq!(Key::symbol('x', 1), Ok(Key(0x7800_0000_0000_0001)));
        assert_eq!(Key::symbol('1', 2), Err(KeyError::Letter('1')));
        assert_eq!(
            Key::symbol('x', MAX_SYMBOL_INDEX + 1),
            Err(KeyError::Index(MAX_SYMBOL_INDEX + 1))
        );
        for bad in ["", "x", "x-1", "17a", "xy1"] {
            assert!(
                matches!(bad.parse::<Key>(), Err(KeyError::Syntax(_))),
                "{bad}"
            );
        }
        assert_eq!("12345".parse::<Key>(), Ok(Key(12345)));
    }
}
