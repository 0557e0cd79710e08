//! Pseudo views for few-shot mapping (METHOD.md §1.4), done properly: the mapping poses are put in the order
//! of a shortest open path through their camera centres, and `K` poses are interpolated between each
//! consecutive pair; training renders them and applies only the depth-prior loss there.
//!
//! # Contract
//! - Input poses are `cam_from_world` (the crate convention). Distances are between camera centres
//!   `c = −Rᵀt` (world coordinates).
//! - Ordering ([`order_centers`], [`order_poses`]): a travelling-salesman PATH (open, any start and end, not a
//!   cycle) minimising `Σ ‖c_{o[k+1]} − c_{o[k]}‖`. For N ≤ [`EXACT_MAX`] (12) it is exact (Held–Karp dynamic
//!   programming over subsets, O(2ᴺ·N²)); above, a heuristic: nearest-neighbour paths from every start (from
//!   [`MAX_STARTS`] evenly spaced starts when N is larger than that) and the input order, each improved by
//!   2-opt (segment reversal) and or-opt (moving a run of 1–3 poses, either way round, anywhere, ends
//!   included) until no move shortens it by more than 1e-12 of its length (above [`IMPROVE_ALL_MAX`] poses
//!   only the [`IMPROVE_BEST`] shortest greedy paths and the input order are improved); the shortest wins.
//!   A one-off cost, measured: N = 35 in ≈ 6 ms, 100 in ≈ 80 ms, 200 in ≈ 0.5 s, 1000 in ≈ 2 s. The result is
//!   never longer than the input order. Deterministic: fixed scan orders, ties to the first found. The
//!   orientation is normalised so that the path starts at the smaller of its two end indices.
//! - Interpolation: [`crate::se3::interpolate_pose`] (centre linear, rotation by SLERP; its contract is there).
//! - Pseudo views ([`pseudo_views`]): for each consecutive pair of the order, `K` poses at
//!   `α(k) = (1 − cos(kπ/(K+1)))/2`, `k = 1..K` (denser near the real views), in path order.
//! - Errors: non-finite poses are an [`crate::Error::Input`].

use nalgebra::Vector3;

use crate::se3::{interpolate_pose, Pose};
use crate::{input_error, Result};

/// Up to this many poses the order is exactly optimal.
pub const EXACT_MAX: usize = 12;
/// Above this many poses, the heuristic starts nearest-neighbour paths from this many evenly spaced poses
/// only.
pub const MAX_STARTS: usize = 200;
/// Up to this many poses every nearest-neighbour path is improved by local search; above, only the
/// [`IMPROVE_BEST`] shortest (and the input order), which bounds the cost for large N.
pub const IMPROVE_ALL_MAX: usize = 200;
pub const IMPROVE_BEST: usize = 8;

/// A visiting order of the poses and its length.
#[derive(Clone, Debug, PartialEq)]
pub struct PathOrder {
    /// A permutation of `0..N`.
    pub order: Vec<usize>,
    /// `Σ ‖c_{order[k+1]} − c_{order[k]}‖`.
    pub length: f64,
    /// Whether `order` is proven optimal (N ≤ [`EXACT_MAX`]).
    pub exact: bool,
}

/// One interpolated pose between `from` and `to` (indices into the input poses) at `alpha`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PseudoView {
    pub cam_from_world: Pose,
    pub from: usize,
    pub to: usize,
    pub alpha: f64,
}

/// The length of the open path visiting `centers` in `order`.
pub fn path_length(centers: &[Vector3<f64>], order: &[usize]) -> f64 {
    order.windows(2).map(|w| (centers[w[1]] - centers[w[0]]).norm()).sum()
}

/// Order camera poses (`cam_from_world`) along a shortest open path through their centres.
pub fn order_poses(poses: &[Pose]) -> Result<PathOrder> {
    check_poses(poses)?;
    order_centers(&poses.iter().map(Pose::camera_center).collect::<Vec<_>>())
}

/// Order points along a shortest open path (exact for N ≤ [`EXACT_MAX`], else the heuristic of the module
/// header).
pub fn order_centers(centers: &[Vector3<f64>]) -> Result<PathOrder> {
    if let Some(i) = centers.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
        return Err(input_error!("camera centre {i} is not finite: {:?}", centers[i]));
    }
    let n = centers.len();
    let dist = Distances::new(centers);
    let (order, exact) = if n <= EXACT_MAX { (held_karp(&dist), true) } else { (heuristic(&dist), false) };
    let order = canonical(order);
    Ok(PathOrder { length: path_length(centers, &order), order, exact })
}

/// `α(k) = (1 − cos(kπ/(K+1)))/2` for `k = 1..=K`.
pub fn interpolation_alphas(k: usize) -> Vec<f64> {
    (1..=k).map(|i| 0.5 * (1.0 - (i as f64 * std::f64::consts::PI / (k + 1) as f64).cos())).collect()
}

/// Order the poses ([`order_poses`]) and interpolate `k` poses between each consecutive pair, in path order:
/// `(N−1)·k` pseudo views (none for fewer than two poses).
pub fn pseudo_views(poses: &[Pose], k: usize) -> Result<Vec<PseudoView>> {
    let path = order_poses(poses)?;
    let alphas = interpolation_alphas(k);
    let mut views = Vec::with_capacity(path.order.len().saturating_sub(1) * k);
    for w in path.order.windows(2) {
        let (from, to) = (w[0], w[1]);
        for &alpha in &alphas {
            views.push(PseudoView {
                cam_from_world: interpolate_pose(&poses[from], &poses[to], alpha),
                from,
                to,
                alpha,
            });
        }
    }
    Ok(views)
}

fn check_poses(poses: &[Pose]) -> Result<()> {
    match poses.iter().position(|p| !p.rotation.iter().chain(p.translation.iter()).all(|v| v.is_finite())) {
        Some(i) => Err(input_error!("pose {i} has non-finite entries")),
        None => Ok(()),
    }
}

/// Reverse the path if needed so that it starts at the smaller end index (a path and its reverse have the
/// same length).
fn canonical(mut order: Vec<usize>) -> Vec<usize> {
    if order.len() > 1 && order[0] > order[order.len() - 1] {
        order.reverse();
    }
    order
}

/// The symmetric distance matrix of the centres, row-major.
struct Distances {
    n: usize,
    d: Vec<f64>,
}

impl Distances {
    fn new(centers: &[Vector3<f64>]) -> Self {
        let n = centers.len();
        let mut d = vec![0.0; n * n];
        for i in 0..n {
            for j in i + 1..n {
                let v = (centers[i] - centers[j]).norm();
                d[i * n + j] = v;
                d[j * n + i] = v;
            }
        }
        Self { n, d }
    }

    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f64 {
        self.d[i * self.n + j]
    }

    fn length(&self, order: &[usize]) -> f64 {
        order.windows(2).map(|w| self.at(w[0], w[1])).sum()
    }

    /// Length of the edge between positions `i` and `i+1` of `order`, 0 when either is outside the path.
    #[inline(always)]
    fn edge(&self, order: &[usize], i: isize) -> f64 {
        if i < 0 || i as usize + 1 >= order.len() {
            0.0
        } else {
            self.at(order[i as usize], order[i as usize + 1])
        }
    }
}

/// Exact shortest open path by dynamic programming over subsets: `best[S][j]` = length of the shortest path
/// visiting exactly the set `S` and ending at `j`.
fn held_karp(dist: &Distances) -> Vec<usize> {
    let n = dist.n;
    if n <= 2 {
        return (0..n).collect();
    }
    let full = (1usize << n) - 1;
    let mut best = vec![f64::INFINITY; (full + 1) * n];
    let mut parent = vec![usize::MAX; (full + 1) * n];
    for j in 0..n {
        best[(1 << j) * n + j] = 0.0;
    }
    for set in 1..=full {
        for j in 0..n {
            let here = best[set * n + j];
            if set & (1 << j) == 0 || here == f64::INFINITY {
                continue;
            }
            for k in 0..n {
                if set & (1 << k) != 0 {
                    continue;
                }
                let next = set | (1 << k);
                let cand = here + dist.at(j, k);
                if cand < best[next * n + k] {
                    best[next * n + k] = cand;
                    parent[next * n + k] = j;
                }
            }
        }
    }
    let mut end = 0;
    for j in 1..n {
        if best[full * n + j] < best[full * n + end] {
            end = j;
        }
    }
    let mut order = Vec::with_capacity(n);
    let (mut set, mut j) = (full, end);
    loop {
        order.push(j);
        let p = parent[set * n + j];
        if p == usize::MAX {
            break;
        }
        set &= !(1 << j);
        j = p;
    }
    order.reverse();
    order
}

/// Greedy path from `start`: always to the nearest unvisited point (ties to the smaller index).
fn nearest_neighbour(dist: &Distances, start: usize) -> Vec<usize> {
    let n = dist.n;
    let mut visited = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut cur = start;
    visited[cur] = true;
    order.push(cur);
    for _ in 1..n {
        let mut next = usize::MAX;
        for (k, _) in visited.iter().enumerate().filter(|(_, &v)| !v) {
            if next == usize::MAX || dist.at(cur, k) < dist.at(cur, next) {
                next = k;
            }
        }
        visited[next] = true;
        order.push(next);
        cur = next;
    }
    order
}

fn heuristic(dist: &Distances) -> Vec<usize> {
    let n = dist.n;
    let starts: Vec<usize> =
        if n <= MAX_STARTS { (0..n).collect() } else { (0..MAX_STARTS).map(|s| s * n / MAX_STARTS).collect() };
    let mut candidates: Vec<Vec<usize>> = starts.iter().map(|&s| nearest_neighbour(dist, s)).collect();
    if n > IMPROVE_ALL_MAX {
        // Keep the shortest greedy paths (stable sort: ties keep the start order).
        candidates.sort_by(|a, b| dist.length(a).total_cmp(&dist.length(b)));
        candidates.truncate(IMPROVE_BEST);
    }
    candidates.push((0..n).collect());
    let mut best: Option<(f64, Vec<usize>)> = None;
    for mut order in candidates {
        improve(dist, &mut order);
        let len = dist.length(&order);
        if best.as_ref().is_none_or(|(b, _)| len < *b) {
            best = Some((len, order));
        }
    }
    best.expect("at least one candidate").1
}

/// 2-opt and or-opt moves until none shortens the path by more than 1e-12 of its length.
fn improve(dist: &Distances, order: &mut Vec<usize>) {
    let tol = 1e-12 * dist.length(order);
    loop {
        let a = two_opt_pass(dist, order, tol);
        let b = or_opt_pass(dist, order, tol);
        if !a && !b {
            break;
        }
    }
}

/// One sweep of segment reversals `order[i..=j]`; returns whether any was applied.
fn two_opt_pass(dist: &Distances, order: &mut [usize], tol: f64) -> bool {
    let n = order.len();
    let mut improved = false;
    for i in 0..n {
        for j in i + 1..n {
            if i == 0 && j == n - 1 {
                continue;
            }
            // Edges (i−1, i) and (j, j+1) become (i−1, j) and (i, j+1); an end of the path has no edge.
            let before = dist.edge(order, i as isize - 1) + dist.edge(order, j as isize);
            let left = if i > 0 { dist.at(order[i - 1], order[j]) } else { 0.0 };
            let right = if j + 1 < n { dist.at(order[i], order[j + 1]) } else { 0.0 };
            if left + right - before < -tol {
                order[i..=j].reverse();
                improved = true;
            }
        }
    }
    improved
}

/// One sweep of moving runs of 1–3 consecutive points elsewhere (either orientation, ends included);
/// returns whether any move was applied.
fn or_opt_pass(dist: &Distances, order: &mut Vec<usize>, tol: f64) -> bool {
    let n = order.len();
    let mut improved = false;
    let mut rest = Vec::with_capacity(n);
    for len in 1..=3usize.min(n.saturating_sub(1)) {
        let mut i = 0;
        while i + len <= n {
            let (s0, s1) = (order[i], order[i + len - 1]);
            let prev = (i > 0).then(|| order[i - 1]);
            let next = (i + len < n).then(|| order[i + len]);
            // Removing the run saves its two attaching edges and adds the edge that closes the gap.
            let mut gain = prev.map_or(0.0, |p| dist.at(p, s0)) + next.map_or(0.0, |q| dist.at(s1, q));
            if let (Some(p), Some(q)) = (prev, next) {
                gain -= dist.at(p, q);
            }
            rest.clear();
            rest.extend_from_slice(&order[..i]);
            rest.extend_from_slice(&order[i + len..]);
            // Insert before rest[pos] (pos = 0: at the start, pos = rest.len(): at the end).
            let mut found: Option<(usize, bool)> = None;
            let mut best_delta = -tol;
            for pos in 0..=rest.len() {
                let u = (pos > 0).then(|| rest[pos - 1]);
                let w = (pos < rest.len()).then(|| rest[pos]);
                for reversed in [false, true] {
                    let (first, last) = if reversed { (s1, s0) } else { (s0, s1) };
                    let mut cost = u.map_or(0.0, |u| dist.at(u, first)) + w.map_or(0.0, |w| dist.at(last, w));
                    if let (Some(u), Some(w)) = (u, w) {
                        cost -= dist.at(u, w);
                    }
                    let delta = cost - gain;
                    if delta < best_delta {
                        best_delta = delta;
                        found = Some((pos, reversed));
                    }
                }
            }
            if let Some((pos, reversed)) = found {
                let mut run: Vec<usize> = order[i..i + len].to_vec();
                if reversed {
                    run.reverse();
                }
                let mut new_order = Vec::with_capacity(n);
                new_order.extend_from_slice(&rest[..pos]);
                new_order.extend_from_slice(&run);
                new_order.extend_from_slice(&rest[pos..]);
                *order = new_order;
                improved = true;
            }
            i += 1;
        }
    }
    improved
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::se3::exp;
    use nalgebra::Vector6;

    fn random_points(seed: u64, n: usize) -> Vec<Vector3<f64>> {
        let mut rng = Rng::new(seed);
        (0..n).map(|_| Vector3::new(rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0))).collect()
    }

    fn random_pose(rng: &mut Rng, angle_scale: f64) -> Pose {
        let d = Vector6::from_fn(|k, _| if k < 3 { rng.uniform(-2.0, 2.0) } else { rng.normal() * angle_scale });
        exp(&d)
    }

    /// Brute force over all permutations (Heap's algorithm).
    fn brute_force(centers: &[Vector3<f64>]) -> f64 {
        let n = centers.len();
        let mut perm: Vec<usize> = (0..n).collect();
        let mut best = path_length(centers, &perm);
        let mut c = vec![0usize; n];
        let mut i = 1;
        while i < n {
            if c[i] < i {
                if i % 2 == 0 {
                    perm.swap(0, i);
                } else {
                    perm.swap(c[i], i);
                }
                best = best.min(path_length(centers, &perm));
                c[i] += 1;
                i = 1;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
        best
    }

    fn is_permutation(order: &[usize], n: usize) -> bool {
        let mut seen = vec![false; n];
        order.len() == n && order.iter().all(|&i| i < n && !std::mem::replace(&mut seen[i], true))
    }

    #[test]
    fn exact_order_matches_brute_force() {
        let mut heuristic_optimal = 0;
        let mut trials = 0;
        for n in 0..=9 {
            for seed in 0..4 {
                let pts = random_points(100 * n as u64 + seed, n);
                let path = order_centers(&pts).unwrap();
                assert!(path.exact && is_permutation(&path.order, n));
                let bf = brute_force(&pts);
                assert!((path.length - bf).abs() < 1e-12 * (1.0 + bf), "n={n}: {} vs {bf}", path.length);
                assert!((path.length - path_length(&pts, &path.order)).abs() < 1e-15 * (1.0 + bf));
                if n >= 2 {
                    assert!(path.order[0] < path.order[n - 1], "canonical orientation");
                }
                // The heuristic alone, on the same small sets: never below the optimum, usually on it.
                if n >= 1 {
                    let h = heuristic(&Distances::new(&pts));
                    assert!(is_permutation(&h, n));
                    let hl = path_length(&pts, &h);
                    assert!(hl >= bf - 1e-12 * (1.0 + bf));
                    trials += 1;
                    heuristic_optimal += usize::from(hl <= bf + 1e-12 * (1.0 + bf));
                }
            }
        }
        assert!(heuristic_optimal * 10 >= trials * 9, "heuristic optimal on {heuristic_optimal}/{trials}");
    }

    #[test]
    fn exact_matches_brute_force_at_the_exact_limit() {
        // N = 12 is the largest exact case; brute force over 12! is too slow, so compare with the optimum
        // of a case with a known answer: points on a line, shuffled (optimum = the span) and on a circle
        // (optimum = N−1 chords).
        let mut rng = Rng::new(9);
        let mut xs: Vec<f64> = (0..12).map(|_| rng.uniform(-5.0, 5.0)).collect();
        let pts: Vec<Vector3<f64>> = xs.iter().map(|&x| Vector3::new(x, 2.0 * x, -x)).collect();
        let path = order_centers(&pts).unwrap();
        xs.sort_by(f64::total_cmp);
        let span = (xs[11] - xs[0]) * 6f64.sqrt();
        assert!((path.length - span).abs() < 1e-12 * span);
        let circle = circle_points(12, 7);
        let chord = 2.0 * (std::f64::consts::PI / 12.0).sin();
        assert!((order_centers(&circle).unwrap().length - 11.0 * chord).abs() < 1e-12);
    }

    fn circle_points(n: usize, seed: u64) -> Vec<Vector3<f64>> {
        // Equally spaced on the unit circle, in a shuffled order.
        let mut idx: Vec<usize> = (0..n).collect();
        let mut rng = Rng::new(seed);
        for i in (1..n).rev() {
            idx.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        idx.iter()
            .map(|&k| {
                let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                Vector3::new(a.cos(), a.sin(), 0.0)
            })
            .collect()
    }

    #[test]
    fn heuristic_is_never_worse_than_the_input_order() {
        for (k, n) in [13, 17, 25, 40, 80].into_iter().enumerate() {
            for seed in 0..3 {
                let pts = random_points(1000 + 10 * k as u64 + seed, n);
                let path = order_centers(&pts).unwrap();
                assert!(!path.exact && is_permutation(&path.order, n));
                let identity: Vec<usize> = (0..n).collect();
                assert!(path.length <= path_length(&pts, &identity));
                // And a 2-opt/or-opt local optimum: no single reversal shortens it.
                let dist = Distances::new(&pts);
                let mut o = path.order.clone();
                assert!(!two_opt_pass(&dist, &mut o, 1e-9 * path.length));
                assert!(!or_opt_pass(&dist, &mut o, 1e-9 * path.length));
            }
        }
        // Already-optimal input orders are kept optimal; structured sets are solved.
        let line: Vec<Vector3<f64>> = (0..30).map(|i| Vector3::new(i as f64 * 0.1, 0.0, 0.0)).collect();
        let path = order_centers(&line).unwrap();
        assert!((path.length - 2.9).abs() < 1e-12);
        assert_eq!(path.order, (0..30).collect::<Vec<_>>());
        let circle = circle_points(30, 3);
        let chord = 2.0 * (std::f64::consts::PI / 30.0).sin();
        assert!((order_centers(&circle).unwrap().length - 29.0 * chord).abs() < 1e-12);
    }

    #[test]
    fn ordering_is_deterministic_and_uses_camera_centres() {
        let mut rng = Rng::new(5);
        let poses: Vec<Pose> = (0..20).map(|_| random_pose(&mut rng, 1.0)).collect();
        let a = order_poses(&poses).unwrap();
        let b = order_poses(&poses).unwrap();
        assert_eq!(a, b);
        let centers: Vec<Vector3<f64>> = poses.iter().map(Pose::camera_center).collect();
        assert_eq!(a, order_centers(&centers).unwrap());
        assert!(order_centers(&[Vector3::new(f64::NAN, 0.0, 0.0)]).is_err());
    }

    #[test]
    fn alphas_follow_the_cosine_spacing() {
        assert!(interpolation_alphas(0).is_empty());
        assert!((interpolation_alphas(1)[0] - 0.5).abs() < 1e-16);
        let a = interpolation_alphas(4);
        for (k, &v) in a.iter().enumerate() {
            let want = (1.0 - ((k + 1) as f64 * std::f64::consts::PI / 5.0).cos()) / 2.0;
            assert!((v - want).abs() < 1e-15);
            assert!((v + a[3 - k] - 1.0).abs() < 1e-15, "symmetric about 1/2");
        }
        assert!(a.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn pseudo_views_follow_the_path() {
        let mut rng = Rng::new(11);
        let poses: Vec<Pose> = (0..8).map(|_| random_pose(&mut rng, 0.5)).collect();
        let path = order_poses(&poses).unwrap();
        let views = pseudo_views(&poses, 3).unwrap();
        assert_eq!(views.len(), 7 * 3);
        let alphas = interpolation_alphas(3);
        for (i, v) in views.iter().enumerate() {
            let (pair, k) = (i / 3, i % 3);
            assert_eq!((v.from, v.to), (path.order[pair], path.order[pair + 1]));
            assert_eq!(v.alpha, alphas[k]);
            assert_eq!(v.cam_from_world, interpolate_pose(&poses[v.from], &poses[v.to], v.alpha));
        }
        assert!(pseudo_views(&poses[..1], 3).unwrap().is_empty());
        assert!(pseudo_views(&[], 3).unwrap().is_empty());
        assert!(pseudo_views(&poses, 0).unwrap().is_empty());
    }
}
