//! Branch-free math for the rasterizer's SIMD loops (std's `exp2` is a libm call per lane), with the scalar
//! twins they are tested against, and the cache hint its walks over depth-ordered lists use.

use wide::{f32x8, u32x8};

/// The coefficients of `2^f ≈ 1 + f·(c₁ + f·(c₂ + …))` on `f ∈ [−½, ½]`, fitted for relative error (1.9e-7
/// in f32, Horner's rule with fused multiply-adds or without). `c₁` is near ln 2 but not ln 2: a fit.
#[allow(clippy::approx_constant)]
const EXP2_POLY: [f32; 5] = [6.931_47e-1, 2.402_224_2e-1, 5.550_733_6e-2, 9.671_513e-3, 1.326_472_7e-3];
/// Lowest exponent [`exp2_neg`] scales by: `2ⁿ·p` with `p ≥ ½√2` stays a normal float.
const EXP2_MIN: f32 = -125.0;
/// Round-to-nearest through the 1.5·2²³ magic constant: vectorises without SSE4.1's `round`, and leaves the
/// integer in the low mantissa bits in two's complement (no float→int conversion, which does not vectorise
/// with Rust's saturating `as`).
const MAGIC: f32 = 12_582_912.0;

/// `2^x` for `x ≤ 0` (inputs below −125 give 2⁻¹²⁵·2^f, ≈ 0 for the renderer; positive inputs are clamped to
/// 0, i.e. give 1): `n = round(x)`, `f = x − n` (exact), a degree-5 polynomial in `f` by Horner's rule with
/// fused multiply-adds ([`mul_add`]), scaled by `2ⁿ` through the exponent bits. Relative error < 2e-7. The
/// rasterizer's exponential: its exponents are pre-scaled by `log₂ e` ([`crate::render::rasterize`]), which
/// saves the natural exponential's Cody–Waite reduction.
#[inline(always)]
pub fn exp2_neg(x: f32) -> f32 {
    let x = if x < EXP2_MIN { EXP2_MIN } else { x };
    let x = if x > 0.0 { 0.0 } else { x };
    let shifted = x + MAGIC;
    let f = x - (shifted - MAGIC);
    let mut p = EXP2_POLY[4];
    for &c in EXP2_POLY[..4].iter().rev() {
        p = mul_add(p, f, c);
    }
    let p = mul_add(p, f, 1.0);
    let n_bits = shifted.to_bits().wrapping_sub(MAGIC.to_bits());
    f32::from_bits(p.to_bits().wrapping_add(n_bits << 23))
}

/// [`exp2_neg`] of `N` vectors, each step applied to all of them before the next, so that their `N`
/// dependency chains overlap (the CPU does not look far enough ahead to overlap them one at a time). The same
/// operations per lane, so the same bits, whatever `UNROLL` says: Horner's five steps written out (`true`; the
/// forward walk's and the Jacobians' choice: `rasterize` 0.963–0.974 and a Gauss-Newton iteration 0.980 against
/// the loop, side by side) or left as a loop (`false`; LLVM keeps this iterator chain rolled). The raster
/// backward keeps the loop: unrolled it ran 9 % fewer instructions but took 1.13–1.17× as long, side by side,
/// with the samples piling up behind its divisions.
#[inline(always)]
pub fn exp2_neg_x8n<const N: usize, const UNROLL: bool>(x: [f32x8; N]) -> [f32x8; N] {
    let x = x.map(|x| x.fast_max(f32x8::splat(EXP2_MIN)).fast_min(f32x8::ZERO));
    let shifted = x.map(|x| x + f32x8::splat(MAGIC));
    let f: [f32x8; N] = std::array::from_fn(|k| x[k] - (shifted[k] - f32x8::splat(MAGIC)));
    let mut p = [f32x8::splat(EXP2_POLY[4]); N];
    let mut step = |c: f32| {
        for k in 0..N {
            p[k] = mul_add_x8(p[k], f[k], f32x8::splat(c));
        }
    };
    if UNROLL {
        for c in [EXP2_POLY[3], EXP2_POLY[2], EXP2_POLY[1], EXP2_POLY[0], 1.0] {
            step(c);
        }
    } else {
        for &c in EXP2_POLY[..4].iter().rev().chain([1.0f32].iter()) {
            step(c);
        }
    }
    std::array::from_fn(|k| {
        let n_bits: u32x8 = wide::bytemuck::cast::<f32x8, u32x8>(shifted[k]) - u32x8::splat(MAGIC.to_bits());
        let p_bits: u32x8 = wide::bytemuck::cast(p[k]);
        wide::bytemuck::cast(p_bits + (n_bits << 23u32))
    })
}

/// `a·b + c`: one fused multiply-add where the build targets FMA, a multiply and an add elsewhere — the
/// scalar twin of [`mul_add_x8`] (`f32::mul_add` would call libm where there is no FMA instruction).
#[inline(always)]
pub fn mul_add(a: f32, b: f32, c: f32) -> f32 {
    if cfg!(target_feature = "fma") {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `a·b + c` on 8 lanes: one fused multiply-add where the build targets FMA (`-C target-cpu=native` on
/// current x86-64), a multiply and an add elsewhere (`wide` would otherwise call libm per lane). For the
/// loops whose results are not required to be bit-identical to a scalar twin.
#[inline(always)]
pub fn mul_add_x8(a: f32x8, b: f32x8, c: f32x8) -> f32x8 {
    if cfg!(target_feature = "fma") {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// Hint the cache to fetch every line of `value` (no effect on results; a no-op off x86-64).
#[inline(always)]
pub(crate) fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        let start = (value as *const T).cast::<i8>();
        for offset in (0..std::mem::size_of::<T>()).step_by(64).chain([std::mem::size_of::<T>() - 1]) {
            // SAFETY: a prefetch only hints the cache; the address lies inside `value`.
            unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(start.add(offset)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_exp2_is_the_scalar_exp2_lane_for_lane() {
        // N = 8 and 4 are what the rasterizer and the Jacobians use; 3 is an odd one. The inputs run past
        // both clamps (below −125, above 0).
        fn check<const N: usize>(k: usize) {
            let xs: [[f32; 8]; N] = std::array::from_fn(|v| {
                std::array::from_fn(|l| -130.0 * ((k * 8 * N + 8 * v + l) as f32 / (2_500.0 * 8.0 * N as f32)) + 0.5)
            });
            let unrolled = exp2_neg_x8n::<N, true>(xs.map(f32x8::from));
            let rolled = exp2_neg_x8n::<N, false>(xs.map(f32x8::from));
            for v in 0..N {
                for l in 0..8 {
                    let want = exp2_neg(xs[v][l]).to_bits();
                    assert_eq!(unrolled[v].to_array()[l].to_bits(), want, "x = {}", xs[v][l]);
                    assert_eq!(rolled[v].to_array()[l].to_bits(), want, "x = {}", xs[v][l]);
                }
            }
        }
        for k in 0..2_500 {
            check::<8>(k);
            check::<4>(k);
            check::<3>(k);
        }
    }

    #[test]
    fn exp2_neg_matches_std_exp2() {
        let mut worst = 0.0f64;
        for k in 0..=400_000 {
            let x = -125.0 * k as f32 / 400_000.0;
            let want = (x as f64).exp2();
            let rel = ((exp2_neg(x) as f64 - want) / want).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp2_neg(0.0), 1.0);
        assert_eq!(exp2_neg(3.0), 1.0);
        assert_eq!(exp2_neg(-1.0), 0.5);
        assert!(exp2_neg(-1000.0) < 1e-37);
    }
}
