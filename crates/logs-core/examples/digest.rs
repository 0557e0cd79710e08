//! Digests of what the rendering passes produce on the benchmarks' fixed-seed scenes: the forward images and
//! state, the splat and Gaussian gradients, the pose gradients. A speed change that claims to change no bits
//! shows it by printing the same lines before and after (a profiling aid, not a test):
//! `cargo run --release -p logs-core --example digest [frustum|room]`.

use logs_core::grad::{backward, backward_pose, rasterize::rasterize_backward, ImageCotangents};
use logs_core::render::{render, RenderSettings};
use logs_core::rng::Rng;
use logs_core::se3::Pose;
use logs_core::synthetic::benchmark_scene;

/// FNV-1a over the values' bits, in order.
fn digest(values: impl IntoIterator<Item = u32>) -> u64 {
    values.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, v| {
        v.to_le_bytes().iter().fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    })
}

fn bits(v: &[f32]) -> impl Iterator<Item = u32> + '_ {
    v.iter().map(|x| x.to_bits())
}

fn main() {
    let scene = std::env::args().nth(1).unwrap_or_else(|| "frustum".into());
    let pose = Pose::identity();
    let (camera, g) = benchmark_scene(&scene).unwrap_or_else(|| panic!("unknown scene {scene:?} (frustum or room)"));
    let mut rng = Rng::new(7);
    let v_color: Vec<f32> = (0..3 * camera.num_pixels()).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let v_depth: Vec<f32> = (0..camera.num_pixels()).map(|_| rng.uniform(-0.1, 0.1) as f32).collect();
    let cot = ImageCotangents { v_color: &v_color, v_depth: Some(&v_depth), v_occupancy: None };
    let (images, state) = render(&g, &camera, &pose, &RenderSettings::default());
    let report = |name: &str, d: u64| println!("{name:<14} {d:016x}");
    report("color", digest(bits(&images.color)));
    report("depth", digest(bits(&images.depth)));
    report("occupancy", digest(bits(&images.occupancy)));
    report("final_t", digest(bits(&state.final_t)));
    report("n_contrib", digest(state.n_contrib.iter().copied()));
    report("tile_lists", digest(state.bins.ids.iter().chain(&state.bins.masks).chain(&state.bins.offsets).copied()));
    let sg = rasterize_backward(&state, &cot);
    let flat = |v: &[f32]| digest(bits(v));
    report(
        "splat_grads",
        flat(&[sg.v_mean2d.concat(), sg.v_conic.concat(), sg.v_opacity, sg.v_color.concat(), sg.v_depth].concat()),
    );
    let (gg, v_pose) = backward(&g, &state, &cot).unwrap();
    let params = [gg.v_means.concat(), gg.v_log_scales.concat(), gg.v_quats.concat(), gg.v_raw_opacities, gg.v_sh];
    report("gaussian_grads", flat(&params.concat()));
    let pose_bits = |p: [f64; 6]| p.into_iter().flat_map(|x| [x.to_bits() as u32, (x.to_bits() >> 32) as u32]);
    report("pose_grad", digest(pose_bits(v_pose)));
    report("pose_only_grad", digest(pose_bits(backward_pose(&g, &state, &cot).unwrap())));
}
