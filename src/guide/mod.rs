//! Guides: the long chapters that used to make up the README, here so that they are on
//! docs.rs beside the API they describe, with their code compiled as doctests.
//!
//! Each module is documentation only (as clap's `_tutorial`).

#[doc = include_str!("command_line.md")]
pub mod command_line {}

#[doc = include_str!("results.md")]
pub mod results {}

#[doc = include_str!("scale.md")]
pub mod scale {}

#[doc = include_str!("logs.md")]
pub mod logs {}

#[doc = include_str!("certification.md")]
pub mod certification {}

#[doc = include_str!("filters.md")]
pub mod filters {}

#[doc = include_str!("incremental.md")]
pub mod incremental {}

#[doc = include_str!("robust.md")]
pub mod robust {}

#[doc = include_str!("inertial.md")]
pub mod inertial {}
