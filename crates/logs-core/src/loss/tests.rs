//! Tests of the losses: values against plain references, gradients against finite differences.

use super::*;
use crate::rng::Rng;

fn random_image(seed: u64, n: usize) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| rng.unit()).collect()
}

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn random_mask(seed: u64, n: usize, p_on: f64) -> Vec<bool> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| rng.unit() < p_on).collect()
}

/// Central differences of `f` at `x`, step `h`, for every coordinate.
fn finite_differences(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            xp[i] = x[i] + h;
            let fp = f(&xp);
            xp[i] = x[i] - h;
            let fm = f(&xp);
            xp[i] = x[i];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

/// `max |a − b| / max |b|`.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn f32_to_f64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// A plain 2-D implementation of the 3DGS SSIM map (121-tap window, explicit zero padding), f64.
fn ssim_map_reference(dims: Dims, x: &[f64], y: &[f64]) -> Vec<f64> {
    let g = ssim_window();
    let (w, h, c) = (dims.width as isize, dims.height as isize, dims.channels);
    let at = |img: &[f64], r: isize, q: isize, ch: usize| {
        if r < 0 || q < 0 || r >= h || q >= w {
            0.0
        } else {
            img[(r * w + q) as usize * c + ch]
        }
    };
    let mut out = vec![0.0; dims.num_values()];
    for r in 0..h {
        for q in 0..w {
            for ch in 0..c {
                let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for a in 0..11isize {
                    for b in 0..11isize {
                        let wgt = g[a as usize] * g[b as usize];
                        let (u, v) = (at(x, r + a - 5, q + b - 5, ch), at(y, r + a - 5, q + b - 5, ch));
                        mx += wgt * u;
                        my += wgt * v;
                        sxx += wgt * u * u;
                        syy += wgt * v * v;
                        sxy += wgt * u * v;
                    }
                }
                let (vx, vy, cxy) = (sxx - mx * mx, syy - my * my, sxy - mx * my);
                out[(r * w + q) as usize * c + ch] = ((2.0 * mx * my + SSIM_C1) * (2.0 * cxy + SSIM_C2))
                    / ((mx * mx + my * my + SSIM_C1) * (vx + vy + SSIM_C2));
            }
        }
    }
    out
}

// Tolerances. The f64 analytic gradients are compared with f64 central differences (h = 1e-6): the
// truncation error h²/6·|f‴| is ≈ 1e-12·O(10), the rounding error ε·|f|/h ≈ 1e-16/1e-6 = 1e-10, against
// largest gradient entries of ≈ 5e-3 (≈ 1/(H·W·C) times O(1)), i.e. ≈ 2e-8 relative — what is measured
// (1e-8…2e-8). 1e-7 keeps a 5× margin while any wrong term (O(1) relative) fails by orders of magnitude.
// The f32 gradients are compared with the f64 ones at 1e-5 relative (measured ≤ 8e-7): f32 rounding is
// 6e-8 per operation, amplified by the cancellation in σ² = E[x²] − μ² (the reference computes it the same
// way) and by the 1/B2 factors.
const FD_TOL: f64 = 1e-7;
const F32_TOL: f64 = 1e-5;

#[test]
fn ssim_window_is_normalised_and_symmetric() {
    let g = ssim_window();
    assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    for k in 0..11 {
        assert_eq!(g[k], g[10 - k]);
    }
    // exp(−25/4.5) relative to the centre.
    assert!((g[0] / g[5] - (-25.0f64 / 4.5).exp()).abs() < 1e-15);
}

#[test]
fn ssim_matches_plain_2d_reference() {
    for (dims, seed) in
        [(Dims::new(13, 11, 3), 1), (Dims::new(4, 17, 1), 2), (Dims::new(23, 6, 2), 3), (Dims::new(40, 30, 3), 4)]
    {
        let x = random_image(seed, dims.num_values());
        let y = random_image(seed + 100, dims.num_values());
        let map = ssim_map_reference(dims, &x, &y);
        let want = 1.0 - map.iter().sum::<f64>() / map.len() as f64;
        let got = dssim(&mut SsimWorkspace::new(), dims, &x, &y, None, Grad::Skip).unwrap();
        assert!((got - want).abs() < 1e-13, "{dims:?}: {got} vs {want}");
        let got32 = dssim(&mut SsimWorkspace::new(), dims, &to_f32(&x), &to_f32(&y), None, Grad::Skip).unwrap();
        assert!((got32 - want).abs() < 1e-5, "{dims:?} f32: {got32} vs {want}");
        // Masked mean: the same map, averaged over the masked pixels.
        let mask = random_mask(seed + 7, dims.num_pixels(), 0.4);
        let c = dims.channels;
        let (mut s, mut n) = (0.0, 0);
        for (p, &on) in mask.iter().enumerate() {
            if on {
                s += map[p * c..(p + 1) * c].iter().sum::<f64>();
                n += c;
            }
        }
        let got = dssim(&mut SsimWorkspace::new(), dims, &x, &y, Some(&mask), Grad::Skip).unwrap();
        assert!((got - (1.0 - s / n as f64)).abs() < 1e-13);
    }
}

#[test]
fn ssim_of_image_with_itself_is_one() {
    let dims = Dims::new(13, 11, 3);
    let x = random_image(5, dims.num_values());
    let mut g = vec![1.0; dims.num_values()];
    let loss = dssim(&mut SsimWorkspace::new(), dims, &x, &x, None, Grad::Set(&mut g)).unwrap();
    assert_eq!(loss, 0.0);
    assert!(g.iter().all(|v| v.abs() < 1e-12), "SSIM is maximal: zero gradient");
    let x32 = to_f32(&x);
    assert_eq!(ssim(dims, &x32, &x32).unwrap(), 1.0);
    let mut g32 = vec![1.0f32; dims.num_values()];
    assert_eq!(dssim(&mut SsimWorkspace::new(), dims, &x32, &x32, None, Grad::Set(&mut g32)).unwrap(), 0.0);
    assert!(g32.iter().all(|&v| v == 0.0), "exactly zero in f32 too");
    assert!(ssim(dims, &x32, &to_f32(&random_image(6, dims.num_values()))).unwrap() < 0.5);
}

#[test]
fn dssim_gradient_matches_finite_differences() {
    for (dims, masked) in [(Dims::new(13, 11, 3), false), (Dims::new(13, 11, 3), true), (Dims::new(9, 12, 1), false)] {
        let n = dims.num_values();
        let x = random_image(11, n);
        // A target correlated with x, so SSIM is neither ≈ 0 nor ≈ 1.
        let y: Vec<f64> = random_image(12, n).iter().zip(&x).map(|(r, v)| 0.6 * v + 0.4 * r).collect();
        let mask = random_mask(13, dims.num_pixels(), 0.5);
        let mask = masked.then_some(&mask[..]);
        let mut ws = SsimWorkspace::new();
        let mut g = vec![0.0; n];
        dssim(&mut ws, dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
        let fd = finite_differences(&x, 1e-6, |xp| {
            dssim(&mut SsimWorkspace::new(), dims, xp, &y, mask, Grad::Skip).unwrap()
        });
        let err = rel_err(&g, &fd);
        assert!(err < FD_TOL, "{dims:?} masked={masked}: relative error {err:e}");
        if masked {
            // Pixels farther than the window radius from every masked pixel do not matter.
            let m = mask.unwrap();
            for p in 0..dims.num_pixels() {
                let (r, q) = ((p / dims.width) as isize, (p % dims.width) as isize);
                let near = (0..dims.num_pixels()).any(|o| {
                    m[o] && ((o / dims.width) as isize - r).abs() <= 5 && ((o % dims.width) as isize - q).abs() <= 5
                });
                if !near {
                    assert!(g[p * dims.channels..(p + 1) * dims.channels].iter().all(|&v| v == 0.0));
                }
            }
        }
        // f32 against f64.
        let mut g32 = vec![0.0f32; n];
        let mut ws32 = SsimWorkspace::new();
        let l32 = dssim(&mut ws32, dims, &to_f32(&x), &to_f32(&y), mask, Grad::Set(&mut g32)).unwrap();
        let l64 = dssim(&mut ws, dims, &x, &y, mask, Grad::Skip).unwrap();
        assert!((l32 - l64).abs() < 1e-5);
        let err32 = rel_err(&f32_to_f64(&g32), &g);
        assert!(err32 < F32_TOL, "{dims:?} f32 gradient: relative error {err32:e}");
    }
}

#[test]
fn dssim_directional_derivative_on_a_larger_image() {
    // Exercises the interior register blocks of both passes (the 13×11 images are mostly border).
    let dims = Dims::new(64, 48, 3);
    let n = dims.num_values();
    let x = random_image(71, n);
    let y: Vec<f64> = random_image(72, n).iter().zip(&x).map(|(r, v)| 0.5 * v + 0.5 * r).collect();
    let v = random_image(73, n).iter().map(|r| r - 0.5).collect::<Vec<_>>();
    let mask = random_mask(74, dims.num_pixels(), 0.7);
    for mask in [None, Some(&mask[..])] {
        let mut ws = SsimWorkspace::new();
        let mut g = vec![0.0; n];
        let loss = dssim(&mut ws, dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
        assert_eq!(loss, dssim(&mut ws, dims, &x, &y, mask, Grad::Skip).unwrap());
        let h = 1e-5;
        let at = |s: f64| {
            let xs: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a + s * b).collect();
            dssim(&mut SsimWorkspace::new(), dims, &xs, &y, mask, Grad::Skip).unwrap()
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        let an: f64 = g.iter().zip(&v).map(|(a, b)| a * b).sum();
        assert!((fd - an).abs() < 1e-7 * an.abs().max(1e-3), "{fd} vs {an}");
    }
}

#[test]
fn workspace_is_reused_across_sizes() {
    let mut ws = SsimWorkspace::<f32>::new();
    for (w, h) in [(30, 20), (7, 5), (30, 20)] {
        let dims = Dims::new(w, h, 3);
        let x = to_f32(&random_image(w as u64, dims.num_values()));
        let y = to_f32(&random_image(h as u64, dims.num_values()));
        let mut g = vec![0.0; dims.num_values()];
        let mut g_fresh = vec![0.0; dims.num_values()];
        let a = dssim(&mut ws, dims, &x, &y, None, Grad::Set(&mut g)).unwrap();
        let b = dssim(&mut SsimWorkspace::new(), dims, &x, &y, None, Grad::Set(&mut g_fresh)).unwrap();
        assert_eq!(a, b);
        assert_eq!(g, g_fresh);
    }
}

#[test]
fn l1_gradient_and_mask() {
    let dims = Dims::new(13, 11, 3);
    let n = dims.num_values();
    let x = random_image(21, n);
    // Keep every |x − y| ≥ 0.01 so the finite differences never cross a kink.
    let y: Vec<f64> =
        random_image(22, n).iter().zip(&x).map(|(r, v)| if (r - v).abs() < 0.01 { v + 0.02 } else { *r }).collect();
    let mask = random_mask(23, dims.num_pixels(), 0.3);
    for mask in [None, Some(&mask[..])] {
        let mut g = vec![0.0; n];
        let loss = l1(dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
        let fd = finite_differences(&x, 1e-6, |xp| l1(dims, xp, &y, mask, Grad::Skip).unwrap());
        assert!(rel_err(&g, &fd) < FD_TOL);
        let (mut s, mut cnt) = (0.0, 0);
        for i in 0..n {
            if mask.is_none_or(|m| m[i / 3]) {
                s += (x[i] - y[i]).abs();
                cnt += 1;
            } else {
                assert_eq!(g[i], 0.0);
            }
        }
        assert!((loss - s / cnt as f64).abs() < 1e-15);
    }
    // Empty mask: 0, zero gradient for Set, untouched buffer for Add.
    let none = vec![false; dims.num_pixels()];
    let mut g = vec![5.0; n];
    assert_eq!(l1(dims, &x, &y, Some(&none), Grad::Set(&mut g)).unwrap(), 0.0);
    assert!(g.iter().all(|&v| v == 0.0));
    let mut g = vec![5.0; n];
    l1(dims, &x, &y, Some(&none), Grad::Add(&mut g, 2.0)).unwrap();
    assert!(g.iter().all(|&v| v == 5.0));
    // Wrong sizes are errors.
    assert!(l1(dims, &x[1..], &y, None, Grad::Skip).is_err());
    assert!(l1(dims, &x, &y, Some(&none[1..]), Grad::Skip).is_err());
    assert!(l1(dims, &x, &y, None, Grad::Set(&mut [0.0; 3])).is_err());
}

#[test]
fn color_loss_combines_and_accumulates() {
    let dims = Dims::new(13, 11, 3);
    let n = dims.num_values();
    let x = random_image(31, n);
    let y: Vec<f64> =
        random_image(32, n).iter().zip(&x).map(|(r, v)| if (r - v).abs() < 0.01 { v + 0.02 } else { *r }).collect();
    let weights = ColorWeights::default();
    let mut ws = SsimWorkspace::new();
    let mut g = vec![0.0; n];
    let parts = color_loss(&mut ws, dims, &x, &y, None, weights, Grad::Set(&mut g)).unwrap();
    assert!((parts.total - (0.8 * parts.l1 + 0.2 * parts.dssim)).abs() < 1e-15);
    let fd = finite_differences(&x, 1e-6, |xp| {
        color_loss(&mut SsimWorkspace::new(), dims, xp, &y, None, weights, Grad::Skip).unwrap().total
    });
    assert!(rel_err(&g, &fd) < FD_TOL);
    // Add with a weight on top of an existing cotangent.
    let base = random_image(33, n);
    let mut acc = base.clone();
    color_loss(&mut ws, dims, &x, &y, None, weights, Grad::Add(&mut acc, 0.5)).unwrap();
    for i in 0..n {
        assert!((acc[i] - (base[i] + 0.5 * g[i])).abs() < 1e-15);
    }
}

fn random_depth(seed: u64, n: usize, invalid_every: usize) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    (0..n).map(|i| if i % invalid_every == 3 { 0.0 } else { rng.uniform(1.0, 4.0) }).collect()
}

#[test]
fn depth_l1_gradient_and_validity() {
    let (w, h) = (13, 11);
    let d = random_depth(41, w * h, 1000);
    let mut sensor = random_depth(42, w * h, 5);
    sensor[7] = f64::NAN;
    for (s, v) in sensor.iter_mut().zip(&d) {
        if *s > 0.0 && (*s - v).abs() < 0.01 {
            *s += 0.05;
        }
    }
    let mut g = vec![0.0; w * h];
    let loss = depth_l1(w, h, &d, &sensor, Grad::Set(&mut g)).unwrap();
    let fd = finite_differences(&d, 1e-6, |dp| depth_l1(w, h, dp, &sensor, Grad::Skip).unwrap());
    assert!(rel_err(&g, &fd) < FD_TOL);
    let valid: Vec<usize> = (0..w * h).filter(|&i| sensor[i] > 0.0).collect();
    let want = valid.iter().map(|&i| (d[i] - sensor[i]).abs()).sum::<f64>() / valid.len() as f64;
    assert!((loss - want).abs() < 1e-14);
    for i in 0..w * h {
        if !valid_sensor(sensor[i]) {
            assert_eq!(g[i], 0.0);
        }
    }
    let mut g = vec![1.0; w * h];
    assert_eq!(depth_l1(w, h, &d, &vec![0.0; w * h], Grad::Set(&mut g)).unwrap(), 0.0);
    assert!(g.iter().all(|&v| v == 0.0));
}

#[test]
fn pearson_gradient_matches_finite_differences() {
    let (w, h) = (13, 11);
    let prior = random_depth(51, w * h, 6);
    // A rendered depth partly correlated with the prior.
    let d: Vec<f64> = random_depth(52, w * h, 1000).iter().zip(&prior).map(|(r, p)| 0.5 * r + 0.7 * p).collect();
    let mut g = vec![0.0; w * h];
    let loss = pearson_depth(w, h, &d, &prior, Grad::Set(&mut g)).unwrap();
    assert!(loss > 0.05 && loss < 0.95, "{loss}");
    let fd = finite_differences(&d, 1e-6, |dp| pearson_depth(w, h, dp, &prior, Grad::Skip).unwrap());
    let err = rel_err(&g, &fd);
    assert!(err < FD_TOL, "{err:e}");
    for i in 0..w * h {
        if prior[i] == 0.0 {
            assert_eq!(g[i], 0.0);
        }
    }
    // f32.
    let mut g32 = vec![0.0f32; w * h];
    let l32 = pearson_depth(w, h, &to_f32(&d), &to_f32(&prior), Grad::Set(&mut g32)).unwrap();
    assert!((l32 - loss).abs() < 1e-6);
    assert!(rel_err(&f32_to_f64(&g32), &g) < F32_TOL);
}

#[test]
fn pearson_is_invariant_to_affine_priors() {
    let (w, h) = (13, 11);
    let prior = random_depth(61, w * h, 6);
    let d: Vec<f64> = random_depth(62, w * h, 1000).iter().zip(&prior).map(|(r, p)| 0.5 * r + 0.7 * p).collect();
    let mut g0 = vec![0.0; w * h];
    let l0 = pearson_depth(w, h, &d, &prior, Grad::Set(&mut g0)).unwrap();
    for (a, b) in [(3.0, 0.5), (0.01, -7.0), (250.0, 1e3)] {
        // Invalid pixels stay invalid (0).
        let p2: Vec<f64> = prior.iter().map(|&p| if p == 0.0 { 0.0 } else { a * p + b }).collect();
        let mut g = vec![0.0; w * h];
        let l = pearson_depth(w, h, &d, &p2, Grad::Set(&mut g)).unwrap();
        assert!((l - l0).abs() < 1e-12, "a={a} b={b}: {l} vs {l0}");
        assert!(rel_err(&g, &g0) < 1e-9);
        // A negated prior anti-correlates: 1 − (−corr).
        let p3: Vec<f64> = p2.iter().map(|&p| -p).collect();
        assert!((pearson_depth(w, h, &d, &p3, Grad::Skip).unwrap() - (2.0 - l0)).abs() < 1e-12);
    }
    // A rendered depth that is an affine map of the prior on the valid pixels is perfect: loss 0, and
    // whatever it is on the invalid pixels does not matter.
    let d2: Vec<f64> =
        prior.iter().enumerate().map(|(i, &p)| if p == 0.0 { i as f64 } else { 2.0 * p + 1.0 }).collect();
    let mut g = vec![0.0; w * h];
    let l = pearson_depth(w, h, &d2, &prior, Grad::Set(&mut g)).unwrap();
    assert!(l.abs() < 1e-14, "{l}");
    assert!(g.iter().all(|v| v.abs() < 1e-12));
    // Degenerate: a constant rendered depth.
    let mut g = vec![1.0; w * h];
    assert_eq!(pearson_depth(w, h, &vec![2.0; w * h], &prior, Grad::Set(&mut g)).unwrap(), 1.0);
    assert!(g.iter().all(|&v| v == 0.0));
}
