//! One pyramid level's objective `F(T, a, b)` on its fixed mask (see the contract of [`super`]): its cost,
//! its gradient at `δ = 0` (for Adam) and its Gauss-Newton normal equations, and the robust functions `ρ`.
//!
//! # Contract
//! - The mask is fixed when the objective is built (from the occupancy of the render the level starts from),
//!   so costs of different iterates of one level are comparable.
//! - Costs are per masked pixel; the normal equations are unnormalised sums in f64, reduced per tile and the
//!   tiles summed in tile order (results do not depend on the thread count).
//! - `∂ρ/∂r` and the IRLS weight `ρ'(r)/r` are consistent with `ρ` (tested by finite differences).

use nalgebra::{SMatrix, SVector, Vector6};
use rayon::prelude::*;

use crate::gaussians::Gaussians;
use crate::grad::{backward_pose, ImageCotangents};
use crate::jacobian::for_each_tile_prepared;
use crate::render::project::Prepared;
use crate::render::project::TILE;
use crate::render::{render, render_prepared, Images, RenderSettings, RenderState};
use crate::se3::Pose;
use crate::Result;

use super::{Level, Loss, RefineOptions};

pub(super) type Matrix8 = SMatrix<f64, 8, 8>;
pub(super) type Vector8 = SVector<f64, 8>;

/// A rendered iterate and its cost on an [`Objective`]. The render state its derivatives need comes beside
/// it from [`Objective::evaluate`], so that a solver can drop it once they are computed: a level then holds
/// one render state at a time, not one per iterate it keeps (each is 64 bytes per Gaussian of the map).
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub pose: Pose,
    pub a: f64,
    pub b: f64,
    pub images: Images,
    pub cost: f64,
}

/// Unnormalised normal equations at an iterate: `H = Σ w JᵀJ`, `g = Σ w Jᵀr` over the masked residuals
/// (parameters `[ρ; φ; a; b]`), `Σ ρ(r)`, `Σ w r²` and the number of residuals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalEquations {
    pub h: Matrix8,
    pub g: Vector8,
    pub cost_sum: f64,
    pub weighted_squares: f64,
    pub residuals: usize,
}

/// One level's objective with its fixed mask.
#[derive(Clone, Debug)]
pub struct Objective<'a> {
    pub level: &'a Level,
    /// `[h, w]` the fixed mask `M`.
    pub mask: Vec<bool>,
    /// `|M|`.
    pub count: usize,
    loss: Loss,
    lambda_geo: f64,
    settings: RenderSettings,
    optimize_brightness: bool,
    /// The map's view-independent projection, when the caller made it ([`Objective::with_prepared`]).
    prepared: Option<&'a Prepared>,
}

/// `ρ(r)`, `ρ'(r)` and the IRLS weight `ρ'(r)/r`.
#[inline]
fn robust(r: f64, huber: Option<f64>) -> (f64, f64, f64) {
    match huber {
        None => {
            let s = if r > 0.0 {
                1.0
            } else if r < 0.0 {
                -1.0
            } else {
                0.0
            };
            (r.abs(), s, 1.0 / r.abs().max(1e-4))
        }
        Some(k) => {
            if r.abs() <= k {
                (r * r / (2.0 * k), r / k, 1.0 / k)
            } else {
                (r.abs() - 0.5 * k, r.signum(), 1.0 / r.abs())
            }
        }
    }
}

/// Per-pixel residual terms shared by the cost, the gradient and the normal equations.
struct PixelTerms {
    ea: f64,
    b: f64,
    huber_c: Option<f64>,
    huber_d: Option<f64>,
    lambda: f64,
}

impl<'a> Objective<'a> {
    /// The objective of `level` with `M = selection ∩ (occupancy > min)`, the occupancy `[h, w]` of the render
    /// the level starts from.
    pub fn new(level: &'a Level, occupancy: &[f32], options: &RefineOptions) -> Result<Self> {
        let mask = crate::mask::with_occupancy(&level.selection, occupancy, options.mask.min_occupancy)?;
        let count = mask.iter().filter(|&&m| m).count();
        Ok(Self {
            level,
            mask,
            count,
            loss: options.loss,
            lambda_geo: options.lambda_geo,
            settings: options.settings,
            optimize_brightness: options.optimize_brightness,
            prepared: None,
        })
    }

    /// Render with `prepared` (made for the Gaussians this objective is evaluated on): the same renders, with
    /// the view-independent part of the projection not made again for each.
    pub fn with_prepared(self, prepared: &'a Prepared) -> Self {
        Self { prepared: Some(prepared), ..self }
    }

    /// The same objective with another mask (`[h, w]`).
    pub fn with_mask(&self, mask: Vec<bool>) -> Self {
        let count = mask.iter().filter(|&&m| m).count();
        Self { mask, count, ..self.clone() }
    }

    fn terms(&self, a: f64, b: f64) -> PixelTerms {
        let (huber_c, huber_d) = match self.loss {
            Loss::L1 => (None, None),
            Loss::Huber { color, depth } => (Some(color), Some(depth)),
        };
        PixelTerms { ea: a.exp(), b, huber_c, huber_d, lambda: self.lambda_geo }
    }

    /// The query depth at pixel `o` and the normalised rendered depth, when the depth term applies there.
    #[inline]
    fn depth_pair(&self, images: &Images, o: usize) -> Option<(f64, f64)> {
        let qd = self.level.depth.as_ref()?[o];
        let occ = images.occupancy[o] as f64;
        if qd > 0.0 && occ > 1e-6 && self.lambda_geo > 0.0 {
            Some((qd as f64, images.depth[o] as f64 / occ))
        } else {
            None
        }
    }

    /// `F` of rendered images at brightness `(a, b)`.
    pub fn cost(&self, images: &Images, a: f64, b: f64) -> f64 {
        if self.count == 0 {
            return f64::NAN;
        }
        self.sum_residuals(images, a, b, |r, k| robust(r, k).0).0 / self.count as f64
    }

    /// `Σ w r²` over the masked residuals of rendered images at brightness `(a, b)` and their number: the
    /// [`NormalEquations`]' `weighted_squares` and `residuals`, without the Jacobians.
    pub fn weighted_squares(&self, images: &Images, a: f64, b: f64) -> (f64, usize) {
        self.sum_residuals(images, a, b, |r, k| robust(r, k).2 * r * r)
    }

    /// `Σ term(r, k)` over the masked colour residuals `r` (Huber threshold `k` of colour) plus
    /// `Σ λgeo·term(r, k)` over the depth residuals, and the number of residuals: rows in parallel, summed in
    /// row order.
    fn sum_residuals(
        &self,
        images: &Images,
        a: f64,
        b: f64,
        term: impl Fn(f64, Option<f64>) -> f64 + Sync,
    ) -> (f64, usize) {
        let t = self.terms(a, b);
        let w = self.level.camera.width as usize;
        let rows: Vec<(f64, usize)> = (0..self.level.camera.height as usize)
            .into_par_iter()
            .map(|r| {
                let (mut sum, mut m) = (0.0, 0);
                for o in r * w..(r + 1) * w {
                    if !self.mask[o] {
                        continue;
                    }
                    for ch in 0..3 {
                        let res = t.ea * images.color[3 * o + ch] as f64 + t.b - self.level.color[3 * o + ch] as f64;
                        sum += term(res, t.huber_c);
                    }
                    m += 3;
                    if let Some((qd, d)) = self.depth_pair(images, o) {
                        sum += t.lambda * term(d - qd, t.huber_d);
                        m += 1;
                    }
                }
                (sum, m)
            })
            .collect();
        (rows.iter().map(|r| r.0).sum::<f64>(), rows.iter().map(|r| r.1).sum())
    }

    /// Render `pose` at this level and evaluate `F`: the iterate and its render state.
    pub fn evaluate(&self, gaussians: &Gaussians, pose: &Pose, a: f64, b: f64) -> (Evaluation, RenderState) {
        let (images, state) = match self.prepared {
            Some(prepared) => render_prepared(
                gaussians,
                prepared,
                &self.level.camera,
                pose,
                &self.settings,
                Some(&self.level.selection),
            ),
            None => render(gaussians, &self.level.camera, pose, &self.settings),
        };
        let cost = self.cost(&images, a, b);
        (Evaluation { pose: *pose, a, b, images, cost }, state)
    }

    /// `∇F` with respect to `[ρ; φ; a; b]` (the pose part through [`backward_pose`]) at `eval`, rendered as
    /// `state`.
    pub fn gradient(&self, gaussians: &Gaussians, eval: &Evaluation, state: &RenderState) -> Result<[f64; 8]> {
        let n = self.level.camera.num_pixels();
        let t = self.terms(eval.a, eval.b);
        let inv = 1.0 / self.count.max(1) as f64;
        let mut v_color = vec![0.0f32; 3 * n];
        let has_depth = self.level.depth.is_some() && self.lambda_geo > 0.0;
        let (mut v_depth, mut v_occ) = (vec![0.0f32; n], vec![0.0f32; n]);
        let (mut ga, mut gb) = (0.0f64, 0.0f64);
        for o in 0..n {
            if !self.mask[o] {
                continue;
            }
            for ch in 0..3 {
                let c = eval.images.color[3 * o + ch] as f64;
                let res = t.ea * c + t.b - self.level.color[3 * o + ch] as f64;
                let d = robust(res, t.huber_c).1 * inv;
                v_color[3 * o + ch] = (d * t.ea) as f32;
                ga += d * t.ea * c;
                gb += d;
            }
            if let Some((qd, d)) = self.depth_pair(&eval.images, o) {
                // D = Σzαt / O: ∂D/∂Σzαt = 1/O, ∂D/∂O = −D/O.
                let g = t.lambda * robust(d - qd, t.huber_d).1 * inv;
                let occ = eval.images.occupancy[o] as f64;
                v_depth[o] = (g / occ) as f32;
                v_occ[o] = (-g * d / occ) as f32;
            }
        }
        let cot = ImageCotangents {
            v_color: &v_color,
            v_depth: has_depth.then_some(&v_depth[..]),
            v_occupancy: has_depth.then_some(&v_occ[..]),
        };
        let p = backward_pose(gaussians, state, &cot)?;
        let (ga, gb) = if self.optimize_brightness { (ga, gb) } else { (0.0, 0.0) };
        Ok([p[0], p[1], p[2], p[3], p[4], p[5], ga, gb])
    }

    /// The normal equations at `eval`, rendered as `state`, from the per-pixel Jacobians (see
    /// [`NormalEquations`]).
    pub fn normal_equations(
        &self,
        gaussians: &Gaussians,
        eval: &Evaluation,
        state: &RenderState,
    ) -> Result<NormalEquations> {
        #[derive(Clone, Copy)]
        struct Sums {
            h: [[f64; 8]; 8],
            g: [f64; 8],
            cost: f64,
            wrr: f64,
            m: usize,
        }
        fn add(s: &mut Sums, j: &[f64; 8], r: f64, w: f64, rho: f64, len: usize) {
            for p in 0..len {
                let wj = w * j[p];
                s.g[p] += wj * r;
                for q in p..len {
                    s.h[p][q] += wj * j[q];
                }
            }
            s.cost += rho;
            s.wrr += w * r * r;
            s.m += 1;
        }
        let t = self.terms(eval.a, eval.b);
        let width = self.level.camera.width as usize;
        let images = &eval.images;
        let brightness = self.optimize_brightness;
        let depth = self.level.depth.is_some() && self.lambda_geo > 0.0;
        let tiles = for_each_tile_prepared(gaussians, self.prepared, state, Some(&self.mask), depth, |tj| {
            let mut s = Sums { h: [[0.0; 8]; 8], g: [0.0; 8], cost: 0.0, wrr: 0.0, m: 0 };
            for r in 0..tj.rows {
                for c in 0..tj.cols {
                    let o = tj.image_index(r, c, width);
                    if !self.mask[o] {
                        continue;
                    }
                    let p = r * TILE as usize + c;
                    for ch in 0..3 {
                        let col = images.color[3 * o + ch] as f64;
                        let res = t.ea * col + t.b - self.level.color[3 * o + ch] as f64;
                        let (rho, _, w) = robust(res, t.huber_c);
                        let d = tj.color(p, ch);
                        let j: [f64; 8] = std::array::from_fn(|k| match k {
                            0..6 => t.ea * d[k] as f64,
                            6 => t.ea * col,
                            _ => 1.0,
                        });
                        add(&mut s, &j, res, w, rho, if brightness { 8 } else { 6 });
                    }
                    if let Some((qd, dn)) = self.depth_pair(images, o) {
                        let res = dn - qd;
                        let (rho, _, w) = robust(res, t.huber_d);
                        let occ = images.occupancy[o] as f64;
                        let (dd, d_occ) = (tj.depth(p), tj.occupancy(p));
                        let j: [f64; 8] =
                            std::array::from_fn(
                                |k| if k < 6 { (dd[k] as f64 - dn * d_occ[k] as f64) / occ } else { 0.0 },
                            );
                        add(&mut s, &j, res, t.lambda * w, t.lambda * rho, 6);
                    }
                }
            }
            s
        })?;
        let mut ne = NormalEquations {
            h: Matrix8::zeros(),
            g: Vector8::zeros(),
            cost_sum: 0.0,
            weighted_squares: 0.0,
            residuals: 0,
        };
        for s in tiles.into_iter().flatten() {
            for p in 0..8 {
                ne.g[p] += s.g[p];
                for q in p..8 {
                    ne.h[(p, q)] += s.h[p][q];
                }
            }
            ne.cost_sum += s.cost;
            ne.weighted_squares += s.wrr;
            ne.residuals += s.m;
        }
        for p in 0..8 {
            for q in 0..p {
                ne.h[(p, q)] = ne.h[(q, p)];
            }
        }
        Ok(ne)
    }
}

/// The pose part `[ρ; φ]` of a step over `(δ, a, b)`.
pub(super) fn tangent(step: &Vector8) -> Vector6<f64> {
    Vector6::from_fn(|k, _| step[k])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_losses_are_consistent() {
        for huber in [None, Some(0.1)] {
            for r in [-0.5, -0.05, 0.02, 0.3] {
                let (rho, d, w) = robust(r, huber);
                let h = 1e-7;
                let fd = (robust(r + h, huber).0 - robust(r - h, huber).0) / (2.0 * h);
                assert!((fd - d).abs() < 1e-6, "{huber:?} {r}: {fd} vs {d}");
                assert!((w * r - d).abs() < 1e-12);
                assert!(rho >= 0.0);
            }
        }
        // Huber matches L1 in the tails up to the constant k/2.
        assert!((robust(2.0, Some(0.1)).0 - (2.0 - 0.05)).abs() < 1e-12);
    }
}
