//! The vertex decoding plan: which property goes to which slot of [`Gaussians`] (the SH degree inferred from
//! the `f_rest_*` count, unknown properties skipped), and the builder that checks every value (finite, f32
//! range, non-zero quaternions) as it fills the arrays.

use super::*;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::Result;

/// Slots per record: `0..3` xyz, `3..6` f_dc, `6..6+R` f_rest (file numbering), then opacity, 3 scales, 4 rots.
pub(super) struct VertexLayout {
    pub(super) sh_degree: usize,
    pub(super) n_rest: usize,
    /// Per file property, in file order: the slot it fills (`None`: skipped) and its type.
    pub(super) props: Vec<(Option<usize>, PropType)>,
    /// The property name of each slot, for messages.
    pub(super) slot_names: Vec<String>,
}

impl VertexLayout {
    pub(super) fn new(element: &ElementDef, name: &str) -> Result<Self> {
        // `f_rest_<n>` with canonical decimal n; anything else starting with f_rest_ is an unknown property.
        let rest_index = |prop: &str| -> Option<usize> {
            let n: usize = prop.strip_prefix("f_rest_")?.parse().ok()?;
            (prop == format!("f_rest_{n}")).then_some(n)
        };
        let n_rest = element.props.iter().filter(|p| rest_index(&p.name).is_some()).count();
        let sh_degree = match n_rest {
            0 => 0,
            9 => 1,
            24 => 2,
            45 => 3,
            _ => {
                return Err(format_error(
                    name,
                    format!(
                        "the vertex element has {n_rest} f_rest_* properties; the 3DGS layout has 0, 9, 24 or 45 \
                         (SH degree 0, 1, 2, 3)"
                    ),
                ))
            }
        };
        let fixed = |prop: &str| -> Option<usize> {
            Some(match prop {
                "x" => 0,
                "y" => 1,
                "z" => 2,
                "f_dc_0" => 3,
                "f_dc_1" => 4,
                "f_dc_2" => 5,
                "opacity" => 6 + n_rest,
                "scale_0" => 7 + n_rest,
                "scale_1" => 8 + n_rest,
                "scale_2" => 9 + n_rest,
                "rot_0" => 10 + n_rest,
                "rot_1" => 11 + n_rest,
                "rot_2" => 12 + n_rest,
                "rot_3" => 13 + n_rest,
                _ => return None,
            })
        };
        let slot_names: Vec<String> = {
            let mut names = property_names(sh_degree);
            names.drain(3..6); // nx ny nz are not slots
            names
        };
        let mut filled = vec![false; slot_names.len()];
        let mut props = Vec::with_capacity(element.props.len());
        for p in &element.props {
            let slot = match rest_index(&p.name) {
                Some(j) if j < n_rest => Some(6 + j),
                Some(j) => {
                    let missing = (0..n_rest).find(|&m| !element.props.iter().any(|q| rest_index(&q.name) == Some(m)));
                    return Err(format_error(
                        name,
                        format!(
                            "the f_rest_* properties are not numbered 0..{}: found f_rest_{j}{}",
                            n_rest - 1,
                            missing.map(|m| format!(", f_rest_{m} is missing")).unwrap_or_default()
                        ),
                    ));
                }
                None => fixed(&p.name),
            };
            if let Some(slot) = slot {
                if !matches!(p.ty, PropType::Scalar(s) if s.is_float()) {
                    return Err(format_error(
                        name,
                        format!("vertex property '{}' has type '{}'; expected float or double", p.name, p.ty),
                    ));
                }
                filled[slot] = true;
            }
            props.push((slot, p.ty));
        }
        let missing: Vec<&str> = slot_names.iter().zip(&filled).filter(|(_, &f)| !f).map(|(n, _)| n.as_str()).collect();
        if !missing.is_empty() {
            return Err(format_error(name, format!("missing required vertex properties: {}", missing.join(", "))));
        }
        Ok(Self { sh_degree, n_rest, props, slot_names })
    }

    pub(super) fn num_slots(&self) -> usize {
        self.slot_names.len()
    }
}

/// Collects decoded records into [`Gaussians`], checking every value.
pub(super) struct Builder<'a> {
    pub(super) layout: &'a VertexLayout,
    pub(super) name: &'a str,
    pub(super) g: Gaussians,
}

impl<'a> Builder<'a> {
    pub(super) fn new(layout: &'a VertexLayout, count: usize, name: &'a str) -> Self {
        let reserve = count.min(MAX_RESERVED_VERTICES);
        let k = num_sh_coeffs(layout.sh_degree);
        let g = Gaussians {
            means: Vec::with_capacity(reserve),
            log_scales: Vec::with_capacity(reserve),
            quats: Vec::with_capacity(reserve),
            raw_opacities: Vec::with_capacity(reserve),
            sh: Vec::with_capacity(reserve * k * 3),
            sh_degree: layout.sh_degree,
        };
        Self { layout, name, g }
    }

    /// Add vertex `i` from its slot values (f32 and f64 file values, both exact in f64).
    pub(super) fn push(&mut self, i: usize, values: &[f64]) -> Result<()> {
        let mut v = [0f32; 59];
        let v = &mut v[..values.len()];
        for (slot, (&x, out)) in values.iter().zip(v.iter_mut()).enumerate() {
            *out = x as f32;
            if !out.is_finite() {
                let problem = if x.is_nan() {
                    "NaN".to_string()
                } else if x.is_infinite() {
                    "infinite".to_string()
                } else {
                    format!("{x:e}, outside the f32 range")
                };
                let prop = &self.layout.slot_names[slot];
                return Err(format_error(self.name, format!("vertex {i}: property '{prop}' is {problem}")));
            }
        }
        let r = self.layout.n_rest;
        let quat = [v[10 + r], v[11 + r], v[12 + r], v[13 + r]];
        // The same threshold as `Gaussians::validate`.
        if quat.iter().map(|x| x * x).sum::<f32>() < 1e-20 {
            return Err(format_error(
                self.name,
                format!("vertex {i}: the rotation quaternion (rot_0..rot_3) is zero or too small to normalise"),
            ));
        }
        let g = &mut self.g;
        g.means.push([v[0], v[1], v[2]]);
        g.sh.extend_from_slice(&v[3..6]);
        let rest_per_channel = r / 3;
        for coeff in 0..rest_per_channel {
            for c in 0..3 {
                g.sh.push(v[6 + c * rest_per_channel + coeff]);
            }
        }
        g.raw_opacities.push(v[6 + r]);
        g.log_scales.push([v[7 + r], v[8 + r], v[9 + r]]);
        g.quats.push(quat);
        Ok(())
    }

    pub(super) fn finish(mut self) -> Result<Gaussians> {
        // Every value was checked on the way in; this is a backstop for the sizes.
        self.g.validate().map_err(|e| format_error(self.name, e.to_string()))?;
        // The arrays grew by doubling past the reservation: without this a map holds up to twice its
        // parameters for as long as it is loaded (24.1 MB for the 13.8 MB of redkitchen's 150k Gaussians).
        let g = &mut self.g;
        g.means.shrink_to_fit();
        g.log_scales.shrink_to_fit();
        g.quats.shrink_to_fit();
        g.raw_opacities.shrink_to_fit();
        g.sh.shrink_to_fit();
        Ok(self.g)
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Binary payload
// ---------------------------------------------------------------------------------------------------------------
