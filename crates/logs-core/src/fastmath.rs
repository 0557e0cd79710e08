//! Branch-free math the compiler can vectorise (std's `exp` is a libm call per lane).

/// `exp(x)` for `x ≤ 0` (inputs below −87 give ≈ 0, positive inputs are clamped to 0, i.e. give 1).
/// Cephes-style: round to `n = x·log2(e)`, Cody–Waite reduction, degree-6 polynomial, scale by `2ⁿ` through the
/// exponent bits. Relative error ≈ 2e-7 — far below the 1/255 alpha quantum of the renderer.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = x.clamp(-87.0, 0.0);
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
    f32::from_bits(e.to_bits().wrapping_add(((n as i32) << 23) as u32))
}

#[cfg(test)]
mod tests {
    use super::*;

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
