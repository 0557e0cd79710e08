"""Type stubs of the Rust extension `logs._core` (see crates/logs-py)."""

from os import PathLike

import numpy as np
import numpy.typing as npt

__version__: str

class Gaussians:
    """A Gaussian map: means [N,3], log_scales [N,3], quats [N,4] wxyz, raw_opacities [N], sh [N,K,3]."""

    def __init__(
        self,
        means: npt.ArrayLike,
        log_scales: npt.ArrayLike,
        quats: npt.ArrayLike,
        raw_opacities: npt.ArrayLike,
        sh: npt.ArrayLike,
    ) -> None: ...
    @staticmethod
    def load(path: str | PathLike[str]) -> Gaussians: ...
    def save(self, path: str | PathLike[str]) -> None: ...
    def __len__(self) -> int: ...
    @property
    def sh_degree(self) -> int: ...
    @property
    def means(self) -> npt.NDArray[np.float32]: ...
    @property
    def log_scales(self) -> npt.NDArray[np.float32]: ...
    @property
    def quats(self) -> npt.NDArray[np.float32]: ...
    @property
    def raw_opacities(self) -> npt.NDArray[np.float32]: ...
    @property
    def sh(self) -> npt.NDArray[np.float32]: ...

class Camera:
    """Pinhole intrinsics in pixels (pixel centres at +0.5) and the image size."""

    def __init__(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> None: ...
    def scaled(self, factor: float) -> Camera: ...
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...

class RenderResult:
    @property
    def color(self) -> npt.NDArray[np.float32]: ...
    @property
    def depth(self) -> npt.NDArray[np.float32]: ...
    @property
    def occupancy(self) -> npt.NDArray[np.float32]: ...
    @property
    def num_intersections(self) -> int: ...
    def backward(
        self,
        v_color: npt.ArrayLike,
        v_depth: npt.ArrayLike | None = None,
        v_occupancy: npt.ArrayLike | None = None,
    ) -> dict[str, npt.NDArray[np.float32] | npt.NDArray[np.float64]]: ...
    def backward_pose(
        self,
        v_color: npt.ArrayLike,
        v_depth: npt.ArrayLike | None = None,
        v_occupancy: npt.ArrayLike | None = None,
    ) -> npt.NDArray[np.float64]: ...

def render(
    gaussians: Gaussians,
    camera: Camera,
    cam_from_world: npt.ArrayLike,
    background: tuple[float, float, float] | None = None,
    near: float = 0.01,
    far: float = 1e10,
) -> RenderResult: ...
def num_threads() -> int:
    """Threads the core runs on: the pool of `set_num_threads`, else rayon's global pool."""
    ...

def set_num_threads(threads: int | None) -> int | None:
    """Run the core on `threads` threads (None: the global pool); returns the previous setting."""
    ...

def synthetic_frustum(
    count: int, sh_degree: int, camera: Camera, cam_from_world: npt.ArrayLike, seed: int = 42
) -> Gaussians: ...
def synthetic_room(
    count: int, sh_degree: int, camera: Camera, cam_from_world: npt.ArrayLike, seed: int = 0
) -> Gaussians: ...

# Pose refinement (crates/logs-py/src/refine.rs over logs_core::refine and logs_core::jacobian).
# (Imported here because this section is appended to the stub.)
from typing import Any  # noqa: E402

def refine_pose(
    gaussians: Gaussians,
    camera: Camera,
    query_color: npt.ArrayLike,
    init_cam_from_world: npt.ArrayLike,
    *,
    query_depth: npt.ArrayLike | None = None,
    keypoints: npt.ArrayLike | None = None,
    optimizer: str = "gauss-newton",
    max_iterations: int | None = None,
    pyramid_levels: int | None = None,
    loss: str | None = None,
    huber_color: float = 0.1,
    huber_depth: float = 0.1,
    lambda_geo: float = 0.01,
    optimize_brightness: bool = True,
    gradient_mask: str = "median",
    gradient_threshold: float | None = None,
    feature_radius: int = 10,
    min_occupancy: float = 0.99,
    lr: float | None = None,
    min_step: float | None = None,
    initial_damping: float | None = None,
    background: tuple[float, float, float] | None = None,
) -> dict[str, Any]:
    """Keys: cam_from_world [4,4] (also "pose"), a, b, accepted, status, iterations, initial_cost, final_cost,
    mask_pixels, covariance [6,6] | None, history (list of dicts), seconds."""
    ...

def pose_jacobian(
    gaussians: Gaussians,
    camera: Camera,
    cam_from_world: npt.ArrayLike,
    background: tuple[float, float, float] | None = None,
) -> dict[str, npt.NDArray[np.float32]]: ...

# Multi-view-stereo depth prior (crates/logs-py/src/mvs.rs over logs_core::mvs). Images are [H,W] grey or
# [H,W,3] colour float32 of their camera's size; poses are cam_from_world [4,4]; depth is float32 camera z in
# the poses' units (0 = none), confidence float32 in [0,1] (0 where there is no depth). Options left at None
# take the core's defaults: num_planes 96, window 7, best_k 2, min_texture 0.005, min_ncc 0.3;
# max_relative_depth_error 0.02, max_reprojection_error 2.0 px, min_consistent_views 1, min_support 3,
# support_relative_depth 0.05.
from collections.abc import Sequence  # noqa: E402

def mvs_depth(
    ref_image: npt.ArrayLike,
    ref_camera: Camera,
    ref_cam_from_world: npt.ArrayLike,
    src_images: Sequence[npt.ArrayLike],
    src_cameras: Sequence[Camera],
    src_poses: Sequence[npt.ArrayLike],
    *,
    depth_min: float,
    depth_max: float,
    num_planes: int | None = None,
    window: int | None = None,
    best_k: int | None = None,
    min_texture: float | None = None,
    min_ncc: float | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """(depth [H,W], confidence [H,W]) of the reference view by a plane sweep against the sources (no
    consistency filter)."""
    ...

def mvs_depth_all(
    images: Sequence[npt.ArrayLike],
    cameras: Sequence[Camera],
    poses: Sequence[npt.ArrayLike],
    neighbours: Sequence[Sequence[int]],
    *,
    depth_min: float | Sequence[float],
    depth_max: float | Sequence[float],
    num_planes: int | None = None,
    window: int | None = None,
    best_k: int | None = None,
    min_texture: float | None = None,
    min_ncc: float | None = None,
    max_relative_depth_error: float | None = None,
    max_reprojection_error: float | None = None,
    min_consistent_views: int | None = None,
    min_support: int | None = None,
    support_relative_depth: float | None = None,
) -> list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]]:
    """Every view swept against its neighbours (indices into the views), then filtered by consistency with
    their maps; bounds once for all views or one per view. One (depth, confidence) per view."""
    ...

def mvs_filter(
    depths: Sequence[npt.ArrayLike],
    confidences: Sequence[npt.ArrayLike],
    cameras: Sequence[Camera],
    poses: Sequence[npt.ArrayLike],
    neighbours: Sequence[Sequence[int]],
    *,
    max_relative_depth_error: float | None = None,
    max_reprojection_error: float | None = None,
    min_consistent_views: int | None = None,
    min_support: int | None = None,
    support_relative_depth: float | None = None,
) -> list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]]:
    """The consistency filter alone, on maps computed before (e.g. by mvs_depth). One (depth, confidence) per
    view."""
    ...
