//! Pinhole camera intrinsics (f64, pixels). Projection `u = fx·x/z + cx`, `v = fy·y/z + cy`; pixel centres at
//! +0.5 (see the crate conventions).

use crate::{input_error, Result};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A validated camera: positive finite focal lengths, finite principal point, non-empty image.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Result<Self> {
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return Err(input_error!("camera focal lengths must be positive and finite, got fx={fx}, fy={fy}"));
        }
        if !(cx.is_finite() && cy.is_finite()) {
            return Err(input_error!("camera principal point must be finite, got cx={cx}, cy={cy}"));
        }
        if width == 0 || height == 0 || width > 16384 || height > 16384 {
            return Err(input_error!("camera size must be between 1 and 16384 pixels, got {width}x{height}"));
        }
        Ok(Self { fx, fy, cx, cy, width, height })
    }

    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The same camera for an image resized by `factor` (0.5 = half size): sizes rounded, the pixel grid kept
    /// consistent (a pixel-centre-at-+0.5 convention scales without offset).
    pub fn scaled(&self, factor: f64) -> Result<Self> {
        if !(factor.is_finite() && factor > 0.0) {
            return Err(input_error!("scale factor must be positive, got {factor}"));
        }
        let width = ((self.width as f64 * factor).round() as u32).max(1);
        let height = ((self.height as f64 * factor).round() as u32).max(1);
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self::new(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)
    }
}
