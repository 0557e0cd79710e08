//! A Gaussian map as structure-of-arrays, in the spaces the optimiser works in.
//!
//! Gaussian `i`: mean `means[i]`, covariance `Σ = R S Sᵀ Rᵀ` with `S = diag(exp(log_scales[i]))` and `R` from the
//! normalised quaternion `quats[i]` (wxyz), opacity `sigmoid(raw_opacities[i])`, colour from the SH
//! coefficients `sh[i·K·3 ..]` laid out `[K, 3]` (K = (degree+1)², coefficient-major, RGB inner).

use crate::{input_error, Result};

/// The parameter arrays in a float type `T`; the map itself is [`Gaussians`] (f32). The f64 instance exists so
/// the reference renderer and finite-difference tests can perturb parameters without f32 rounding.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianSet<T> {
    /// `[N, 3]` world positions.
    pub means: Vec<[T; 3]>,
    /// `[N, 3]` natural logarithms of the standard deviations along the local axes.
    pub log_scales: Vec<[T; 3]>,
    /// `[N, 4]` rotations, wxyz, not necessarily normalised (must be non-zero).
    pub quats: Vec<[T; 4]>,
    /// `[N]` opacity logits.
    pub raw_opacities: Vec<T>,
    /// `[N, K, 3]` spherical-harmonic coefficients, K = (sh_degree+1)².
    pub sh: Vec<T>,
    /// 0..=3.
    pub sh_degree: usize,
}

/// A Gaussian map (f32 parameters).
pub type Gaussians = GaussianSet<f32>;

impl<T> GaussianSet<T> {
    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    pub fn num_sh_coeffs(&self) -> usize {
        num_sh_coeffs(self.sh_degree)
    }

    /// The `[K, 3]` SH block of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[T] {
        let k3 = self.num_sh_coeffs() * 3;
        &self.sh[i * k3..(i + 1) * k3]
    }
}

/// Number of SH coefficients per colour channel for a degree.
pub const fn num_sh_coeffs(degree: usize) -> usize {
    (degree + 1) * (degree + 1)
}

impl Gaussians {
    /// Build and validate (sizes agree, degree ≤ 3, every value finite, quaternions non-zero).
    pub fn new(
        means: Vec<[f32; 3]>,
        log_scales: Vec<[f32; 3]>,
        quats: Vec<[f32; 4]>,
        raw_opacities: Vec<f32>,
        sh: Vec<f32>,
        sh_degree: usize,
    ) -> Result<Self> {
        let g = Self { means, log_scales, quats, raw_opacities, sh, sh_degree };
        g.validate()?;
        Ok(g)
    }

    /// The same parameters in f64 (exact).
    pub fn to_f64(&self) -> GaussianSet<f64> {
        GaussianSet {
            means: self.means.iter().map(|v| v.map(f64::from)).collect(),
            log_scales: self.log_scales.iter().map(|v| v.map(f64::from)).collect(),
            quats: self.quats.iter().map(|v| v.map(f64::from)).collect(),
            raw_opacities: self.raw_opacities.iter().map(|&v| v as f64).collect(),
            sh: self.sh.iter().map(|&v| v as f64).collect(),
            sh_degree: self.sh_degree,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let n = self.means.len();
        if self.sh_degree > 3 {
            return Err(input_error!("SH degree must be 0..=3, got {}", self.sh_degree));
        }
        let sizes = [
            ("log_scales", self.log_scales.len(), n),
            ("quats", self.quats.len(), n),
            ("raw_opacities", self.raw_opacities.len(), n),
            ("sh", self.sh.len(), n * self.num_sh_coeffs() * 3),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return Err(input_error!("{name} has {got} values, expected {want} for {n} Gaussians"));
            }
        }
        let finite = |name: &str, values: &[f32]| -> Result<()> {
            match values.iter().position(|v| !v.is_finite()) {
                Some(k) => Err(input_error!("{name} has a non-finite value at flat index {k}")),
                None => Ok(()),
            }
        };
        finite("means", self.means.as_flattened())?;
        finite("log_scales", self.log_scales.as_flattened())?;
        finite("quats", self.quats.as_flattened())?;
        finite("raw_opacities", &self.raw_opacities)?;
        finite("sh", &self.sh)?;
        if let Some(i) = self.quats.iter().position(|q| q.iter().map(|x| x * x).sum::<f32>() < 1e-20) {
            return Err(input_error!("quats[{i}] is zero; a rotation quaternion must be non-zero"));
        }
        Ok(())
    }
}
