//! Branch-free math for the rasterizer's SIMD loops (std's `exp` is a libm call per lane), with the scalar
//! twin it is tested against.

use wide::{f32x8, u32x8};

/// `exp(x)` for `x ≤ 0` (inputs below −87 give ≈ 0, positive inputs are clamped to 0, i.e. give 1).
/// Cephes-style: round to `n = x·log2(e)`, Cody–Waite reduction, degree-6 polynomial, scale by `2ⁿ` through the
/// exponent bits. Relative error ≈ 2e-7 — far below the 1/255 alpha quantum of the renderer.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 0.0 { 0.0 } else { x };
    // Round-to-nearest through the 1.5·2²³ magic constant: vectorises without SSE4.1's `round`.
    const MAGIC: f32 = 12_582_912.0;
    let n = (x * std::f32::consts::LOG2_E + MAGIC) - MAGIC;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // `n` as an integer without a float→int conversion (which does not vectorise with Rust's saturating
    // `as`): after adding MAGIC, the low mantissa bits hold `n` in two's complement.
    let n_bits = (x * std::f32::consts::LOG2_E + MAGIC).to_bits().wrapping_sub(MAGIC.to_bits());
    f32::from_bits(e.to_bits().wrapping_add(n_bits << 23))
}

/// [`exp_neg`] on 8 lanes: the same reduction and polynomial, lane by lane.
#[inline(always)]
pub fn exp_neg_x8(x: f32x8) -> f32x8 {
    exp_neg_x8n([x])[0]
}

/// [`exp_neg_x8`] of `N` vectors, each step applied to all of them before the next, so that their `N`
/// dependency chains (about 20 operations each) overlap. The same operations per lane, so the same bits.
#[inline(always)]
pub fn exp_neg_x8n<const N: usize>(x: [f32x8; N]) -> [f32x8; N] {
    const MAGIC: f32 = 12_582_912.0;
    let x = x.map(|x| x.fast_max(f32x8::splat(-87.0)).fast_min(f32x8::ZERO));
    let shifted = x.map(|x| x * f32x8::splat(std::f32::consts::LOG2_E) + f32x8::splat(MAGIC));
    let r: [f32x8; N] = std::array::from_fn(|k| {
        let n = shifted[k] - f32x8::splat(MAGIC);
        x[k] - n * f32x8::splat(0.693_359_4) - n * f32x8::splat(-2.121_944_4e-4)
    });
    let mut p = [f32x8::splat(1.987_569_1e-4); N];
    for c in [1.398_2e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5] {
        for k in 0..N {
            p[k] = p[k] * r[k] + f32x8::splat(c);
        }
    }
    std::array::from_fn(|k| {
        let e = p[k] * r[k] * r[k] + r[k] + f32x8::ONE;
        let n_bits: u32x8 = wide::bytemuck::cast::<f32x8, u32x8>(shifted[k]) - u32x8::splat(MAGIC.to_bits());
        let e_bits: u32x8 = wide::bytemuck::cast(e);
        wide::bytemuck::cast(e_bits + (n_bits << 23u32))
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_x8_matches_scalar_twin() {
        for k in 0..20_000 {
            let lanes: [f32; 8] = std::array::from_fn(|l| -90.0 * ((k * 8 + l) as f32 / 160_000.0) + 0.5);
            let fast = exp_neg_x8(f32x8::from(lanes)).to_array();
            for l in 0..8 {
                assert_eq!(fast[l], exp_neg(lanes[l]), "x = {}", lanes[l]);
            }
        }
    }

    #[test]
    fn interleaved_exp_is_the_scalar_exp_lane_for_lane() {
        // N = 8 and 4 are what the rasterizer and the Jacobians use; 3 is an odd one.
        fn check<const N: usize>(k: usize) {
            let xs: [[f32; 8]; N] = std::array::from_fn(|v| {
                std::array::from_fn(|l| -90.0 * ((k * 8 * N + 8 * v + l) as f32 / (2_500.0 * 8.0 * N as f32)) + 0.5)
            });
            let many = exp_neg_x8n(xs.map(f32x8::from));
            for v in 0..N {
                for l in 0..8 {
                    assert_eq!(many[v].to_array()[l].to_bits(), exp_neg(xs[v][l]).to_bits(), "x = {}", xs[v][l]);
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
    fn exp_neg_matches_std_exp() {
        let mut worst = 0.0f64;
        for k in 0..=200_000 {
            let x = -87.0 * k as f32 / 200_000.0;
            let want = (x as f64).exp();
            let rel = ((exp_neg(x) as f64 - want) / want).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(3.0), 1.0);
        assert!(exp_neg(-1000.0) < 1e-37);
    }
}
