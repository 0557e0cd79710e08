//! Real spherical harmonics up to degree 3, in the basis and sign convention of the reference 3DGS code, and
//! their derivatives with respect to the (unit) view direction.
//!
//! Colour of a Gaussian seen along unit direction `d`: `c = max(0, Σ_k basis_k(d)·sh_k + 0.5)` per channel.

use nalgebra::RealField;

pub const C0: f64 = 0.282_094_791_773_878_14;
pub const C1: f64 = 0.488_602_511_902_919_9;
pub const C2: [f64; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
pub const C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

#[inline(always)]
fn c<T: RealField + Copy>(x: f64) -> T {
    nalgebra::convert(x)
}

/// Basis values `[16]` (entries past `(degree+1)²` are left untouched) at unit direction `d`.
#[inline]
pub fn basis<T: RealField + Copy>(degree: usize, d: [T; 3], out: &mut [T; 16]) {
    let [x, y, z] = d;
    out[0] = c(C0);
    if degree == 0 {
        return;
    }
    out[1] = -c::<T>(C1) * y;
    out[2] = c::<T>(C1) * z;
    out[3] = -c::<T>(C1) * x;
    if degree == 1 {
        return;
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    out[4] = c::<T>(C2[0]) * x * y;
    out[5] = c::<T>(C2[1]) * y * z;
    out[6] = c::<T>(C2[2]) * (c::<T>(2.0) * zz - xx - yy);
    out[7] = c::<T>(C2[3]) * x * z;
    out[8] = c::<T>(C2[4]) * (xx - yy);
    if degree == 2 {
        return;
    }
    out[9] = c::<T>(C3[0]) * y * (c::<T>(3.0) * xx - yy);
    out[10] = c::<T>(C3[1]) * x * y * z;
    out[11] = c::<T>(C3[2]) * y * (c::<T>(4.0) * zz - xx - yy);
    out[12] = c::<T>(C3[3]) * z * (c::<T>(2.0) * zz - c::<T>(3.0) * xx - c::<T>(3.0) * yy);
    out[13] = c::<T>(C3[4]) * x * (c::<T>(4.0) * zz - xx - yy);
    out[14] = c::<T>(C3[5]) * z * (xx - yy);
    out[15] = c::<T>(C3[6]) * x * (xx - c::<T>(3.0) * yy);
}

/// Derivatives `∂basis_k/∂(x, y, z)` `[16][3]` at `d`, treating `d`'s components as independent.
#[inline]
pub fn basis_grad<T: RealField + Copy>(degree: usize, d: [T; 3], out: &mut [[T; 3]; 16]) {
    let [x, y, z] = d;
    let zero = T::zero();
    out[0] = [zero; 3];
    if degree == 0 {
        return;
    }
    let c1 = c::<T>(C1);
    out[1] = [zero, -c1, zero];
    out[2] = [zero, zero, c1];
    out[3] = [-c1, zero, zero];
    if degree == 1 {
        return;
    }
    let two = c::<T>(2.0);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let k = C2.map(c::<T>);
    out[4] = [k[0] * y, k[0] * x, zero];
    out[5] = [zero, k[1] * z, k[1] * y];
    out[6] = [-two * k[2] * x, -two * k[2] * y, c::<T>(4.0) * k[2] * z];
    out[7] = [k[3] * z, zero, k[3] * x];
    out[8] = [two * k[4] * x, -two * k[4] * y, zero];
    if degree == 2 {
        return;
    }
    let k = C3.map(c::<T>);
    let (three, four, six, eight) = (c::<T>(3.0), c::<T>(4.0), c::<T>(6.0), c::<T>(8.0));
    out[9] = [six * k[0] * x * y, k[0] * (three * xx - three * yy), zero];
    out[10] = [k[1] * y * z, k[1] * x * z, k[1] * x * y];
    out[11] = [-two * k[2] * x * y, k[2] * (four * zz - xx - three * yy), eight * k[2] * y * z];
    out[12] = [-six * k[3] * x * z, -six * k[3] * y * z, k[3] * (six * zz - three * xx - three * yy)];
    out[13] = [k[4] * (four * zz - three * xx - yy), -two * k[4] * x * y, eight * k[4] * x * z];
    out[14] = [two * k[5] * x * z, -two * k[5] * y * z, k[5] * (xx - yy)];
    out[15] = [k[6] * (three * xx - three * yy), -six * k[6] * x * y, zero];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_grad_matches_finite_differences() {
        let d = [0.3f64, -0.5, 0.81];
        let mut g = [[0.0; 3]; 16];
        basis_grad(3, d, &mut g);
        let h = 1e-6;
        for axis in 0..3 {
            let (mut dp, mut dm) = (d, d);
            dp[axis] += h;
            dm[axis] -= h;
            let (mut bp, mut bm) = ([0.0; 16], [0.0; 16]);
            basis(3, dp, &mut bp);
            basis(3, dm, &mut bm);
            for k in 0..16 {
                let fd = (bp[k] - bm[k]) / (2.0 * h);
                assert!((fd - g[k][axis]).abs() < 1e-8, "k={k} axis={axis}: {fd} vs {}", g[k][axis]);
            }
        }
    }

    #[test]
    fn degree_zero_is_constant() {
        let mut b = [0.0f32; 16];
        basis(0, [1.0, 0.0, 0.0], &mut b);
        assert_eq!(b[0], C0 as f32);
    }
}
