//! Rendering a Gaussian map from a camera: project → bin into tiles → rasterize.
//!
//! [`render`] returns the images and a [`RenderState`] holding what the backward pass
//! ([`crate::grad`]) needs, so gradients are computed against exactly the forward pass that produced them.
//! [`reference`] is the plain per-pixel twin the fast path is tested against.

pub mod project;
pub(crate) mod project_x8;
pub mod rasterize;
pub mod reference;
pub mod tiles;

pub use project::{RenderSettings, Splat};
pub use rasterize::Rendered;
pub use tiles::TileBins;

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::se3::Pose;

/// What the forward pass leaves for the backward pass.
#[derive(Clone, Debug)]
pub struct RenderState {
    pub camera: Camera,
    pub cam_from_world: Pose,
    pub settings: RenderSettings,
    /// `[N]` index-aligned with the Gaussians.
    pub splats: Vec<Splat>,
    pub bins: TileBins,
    pub final_t: Vec<f32>,
    pub n_contrib: Vec<u32>,
}

/// The rendered images: colour `[H, W, 3]`, depth `[H, W]`, occupancy `[H, W]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Images {
    pub color: Vec<f32>,
    pub depth: Vec<f32>,
    pub occupancy: Vec<f32>,
}

/// Render `gaussians` seen by `camera` at `cam_from_world`.
pub fn render(
    gaussians: &Gaussians,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
) -> (Images, RenderState) {
    let splats = project::project(gaussians, camera, cam_from_world, settings);
    finish(splats, camera, cam_from_world, settings, None)
}

/// [`render`] with the view-independent part of the projection made once ([`project::Prepared`], for many
/// renders of one map), of the pixels `only` (`[H, W]`) marks (all with `None`): the same images and state
/// there, bit for bit; the other pixels are left unrendered ([`rasterize::rasterize_only`]).
pub fn render_prepared(
    gaussians: &Gaussians,
    prepared: &project::Prepared,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
    only: Option<&[bool]>,
) -> (Images, RenderState) {
    let splats = project::project_prepared(gaussians, prepared, camera, cam_from_world, settings);
    finish(splats, camera, cam_from_world, settings, only)
}

/// Bin and rasterize projected splats.
fn finish(
    splats: Vec<Splat>,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
    only: Option<&[bool]>,
) -> (Images, RenderState) {
    let bins = tiles::bin(&splats, camera);
    let out = rasterize::rasterize_only(&splats, &bins, camera, settings.background, only);
    let images = Images { color: out.color, depth: out.depth, occupancy: out.occupancy };
    let state = RenderState {
        camera: *camera,
        cam_from_world: *cam_from_world,
        settings: *settings,
        splats,
        bins,
        final_t: out.final_t,
        n_contrib: out.n_contrib,
    };
    (images, state)
}
