//! Hot numeric loops compiled twice — for baseline x86-64 (2-wide `f64` vectors, SSE2) and for
//! AVX2 (4-wide) — with the choice made at run time by pulp, faer's SIMD layer: one binary runs
//! on any x86-64 and uses the wider vectors where the CPU has them. The results are the same
//! bit for bit: Rust never fuses `a * b + c` into one rounding and LLVM reorders no
//! floating-point sum, so only the vector width changes.
//!
//! Used where it was measured to pay: the block factorisation and substitution with 6×6 or
//! mixed blocks, and the Schur complement's landmark reduction. (Blocks of 1 to 3 and the
//! normal equations' assembly, tried the same way, ran no faster.)
//!
//! A kernel is a [`pulp::WithSimd`] whose `with_simd` is `#[inline(always)]` and whose loops are
//! in `#[inline(always)]` functions: only code inlined into pulp's AVX2 entry point is compiled
//! for AVX2 (a closure's body is not, which is why the kernels are small structs).

/// Runs `kernel` compiled for the best instruction set the CPU has.
#[inline]
pub(super) fn vectorized<K: pulp::WithSimd>(kernel: K) -> K::Output {
    pulp::Arch::new().dispatch(kernel)
}
