"""Type stubs of the Rust extension `logs._core` (see crates/logs-py). Checked against the built module by
`python -m mypy.stubtest logs._core` (tests/test_stubs.py, .ci/run): a stale stub fails the tests."""

from collections.abc import Callable, Sequence
from functools import partial
from os import PathLike
from typing import Any, ClassVar, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "Gaussians",
    "Camera",
    "RenderResult",
    "render",
    "num_threads",
    "set_num_threads",
    "synthetic_frustum",
    "synthetic_room",
    "TrainView",
    "PseudoTarget",
    "TrainConfig",
    "StepReport",
    "Trainer",
    "make_pseudo_views",
    "psnr",
    "Optimizer",
    "Loss",
    "GradientMask",
    "RefineOptions",
    "IterationRecord",
    "RefineResult",
    "refine_pose",
    "pose_jacobian",
    "mvs_depth",
    "mvs_depth_all",
    "mvs_filter",
    "DepthViews",
    "IcpResult",
]

__version__: str

@final
class Gaussians:
    """A Gaussian map: means [N,3], log_scales [N,3], quats [N,4] wxyz, raw_opacities [N], sh [N,K,3]."""

    def __new__(
        cls,
        means: npt.ArrayLike,
        log_scales: npt.ArrayLike,
        quats: npt.ArrayLike,
        raw_opacities: npt.ArrayLike,
        sh: npt.ArrayLike,
    ) -> Gaussians: ...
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

@final
class Camera:
    """Pinhole intrinsics in pixels (pixel centres at +0.5) and the image size."""

    def __new__(cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> Camera: ...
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

@final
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

@final
class Optimizer:
    """Which optimiser refines the pose; arguments also take the value ("gauss-newton", "adam")."""

    GAUSS_NEWTON: ClassVar[Optimizer]
    ADAM: ClassVar[Optimizer]
    @property
    def value(self) -> str: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class Loss:
    """The robust function of the residuals ("l1", "huber")."""

    L1: ClassVar[Loss]
    HUBER: ClassVar[Loss]
    @property
    def value(self) -> str: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class GradientMask:
    """How `M_grad` thresholds the Scharr magnitude ("median", "absolute", "none")."""

    MEDIAN: ClassVar[GradientMask]
    ABSOLUTE: ClassVar[GradientMask]
    NONE: ClassVar[GradientMask]
    @property
    def value(self) -> str: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class RefineOptions:
    """Everything that configures `refine_pose`: the optimiser's preset in the core, overridden by the keywords
    given (`print(RefineOptions())` shows every setting). Settings are validated when set; the optimiser is
    fixed at construction."""

    def __new__(
        cls,
        *,
        optimizer: Optimizer | str | None = None,
        loss: Loss | str | None = None,
        huber_color: float | None = None,
        huber_depth: float | None = None,
        max_iterations: int | None = None,
        pyramid_levels: int | None = None,
        lambda_geo: float | None = None,
        optimize_brightness: bool | None = None,
        gradient_mask: GradientMask | str | None = None,
        gradient_threshold: float | None = None,
        feature_radius: int | None = None,
        min_occupancy: float | None = None,
        min_step: float | None = None,
        lr: float | None = None,
        beta1: float | None = None,
        beta2: float | None = None,
        eps: float | None = None,
        initial_damping: float | None = None,
        min_relative_decrease: float | None = None,
        max_rejections: int | None = None,
        background: tuple[float, float, float] | None = None,
    ) -> RefineOptions: ...
    def as_dict(self) -> dict[str, Any]: ...
    def __copy__(self) -> RefineOptions: ...
    def __deepcopy__(self, memo: Any, /) -> RefineOptions: ...
    def __reduce__(self) -> tuple[partial[RefineOptions], tuple[()]]: ...
    def __eq__(self, other: object, /) -> bool: ...
    __hash__: ClassVar[None]  # type: ignore[assignment]
    @property
    def optimizer(self) -> Optimizer: ...
    @property
    def loss(self) -> Loss: ...
    @loss.setter
    def loss(self, value: Loss | str, /) -> None: ...
    huber_color: float
    huber_depth: float
    max_iterations: int
    pyramid_levels: int
    lambda_geo: float
    optimize_brightness: bool
    @property
    def gradient_mask(self) -> GradientMask: ...
    @gradient_mask.setter
    def gradient_mask(self, value: GradientMask | str, /) -> None: ...
    @property
    def gradient_threshold(self) -> float | None: ...
    @gradient_threshold.setter
    def gradient_threshold(self, value: float, /) -> None: ...
    feature_radius: int
    min_occupancy: float
    min_step: float
    lr: float
    beta1: float
    beta2: float
    eps: float
    initial_damping: float
    min_relative_decrease: float
    max_rejections: int
    background: tuple[float, float, float]

@final
class IterationRecord:
    """One step the refinement tried (also what a `refine_pose` callback receives)."""

    @property
    def level(self) -> int: ...
    @property
    def cost(self) -> float: ...
    @property
    def step_norm(self) -> float: ...
    @property
    def accepted(self) -> bool: ...
    @property
    def damping(self) -> float: ...
    def as_dict(self) -> dict[str, Any]: ...
    def __eq__(self, other: object, /) -> bool: ...
    __hash__: ClassVar[None]  # type: ignore[assignment]

@final
class RefineResult:
    """What `refine_pose` found; `as_dict()` gives the fields as a plain dict (history as dicts)."""

    @property
    def cam_from_world(self) -> npt.NDArray[np.float64]: ...
    @property
    def a(self) -> float: ...
    @property
    def b(self) -> float: ...
    @property
    def accepted(self) -> bool: ...
    @property
    def status(self) -> str:
        """ "converged" | "max_iterations" | "empty_mask" | "cancelled"."""
        ...
    @property
    def iterations(self) -> int: ...
    @property
    def initial_cost(self) -> float: ...
    @property
    def final_cost(self) -> float: ...
    @property
    def mask_pixels(self) -> int: ...
    @property
    def covariance(self) -> npt.NDArray[np.float64] | None: ...
    @property
    def history(self) -> list[IterationRecord]: ...
    @property
    def seconds(self) -> float: ...
    def as_dict(self) -> dict[str, Any]: ...

def refine_pose(
    gaussians: Gaussians,
    camera: Camera,
    query_color: npt.ArrayLike,
    init_cam_from_world: npt.ArrayLike,
    *,
    options: RefineOptions | None = None,
    query_depth: npt.ArrayLike | None = None,
    keypoints: npt.ArrayLike | None = None,
    callback: Callable[[IterationRecord], bool | None] | None = None,
) -> RefineResult:
    """`callback` returning False (or raising) stops the refinement (status "cancelled")."""
    ...

def pose_jacobian(
    gaussians: Gaussians,
    camera: Camera,
    cam_from_world: npt.ArrayLike,
    background: tuple[float, float, float] | None = None,
) -> dict[str, npt.NDArray[np.float32]]: ...

# Map training (crates/logs-py/src/train.rs over logs_core::train).

@final
class TrainView:
    """A posed training image: color [H,W,3] float32, optional sensor depth and depth prior [H,W]."""

    def __new__(
        cls,
        camera: Camera,
        cam_from_world: npt.ArrayLike,
        color: npt.ArrayLike,
        depth: npt.ArrayLike | None = None,
        depth_prior: npt.ArrayLike | None = None,
    ) -> TrainView: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def cam_from_world(self) -> npt.NDArray[np.float64]: ...
    @property
    def color(self) -> npt.NDArray[np.float32]: ...
    @property
    def depth(self) -> npt.NDArray[np.float32] | None: ...
    @property
    def depth_prior(self) -> npt.NDArray[np.float32] | None: ...

@final
class PseudoTarget:
    """A pseudo view: a pose between mapping views with a depth prior [H,W] for the Pearson loss."""

    def __new__(
        cls, camera: Camera, cam_from_world: npt.ArrayLike, depth_prior: npt.ArrayLike
    ) -> PseudoTarget: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def cam_from_world(self) -> npt.NDArray[np.float64]: ...
    @property
    def depth_prior(self) -> npt.NDArray[np.float32]: ...

@final
class TrainConfig:
    """The training settings; the defaults are the core's (`print(TrainConfig())` shows them)."""

    def __new__(
        cls,
        *,
        iterations: int | None = None,
        lambda_dssim: float | None = None,
        lambda_depth: float | None = None,
        lambda_pearson: float | None = None,
        pseudo_every: int | None = None,
        densify_from: int | None = None,
        densify_until: int | None = None,
        densify_every: int | None = None,
        opacity_reset_every: int | None = None,
        sh_increase_every: int | None = None,
        grad_threshold: float | None = None,
        percent_dense: float | None = None,
        min_opacity: float | None = None,
        max_screen_size: float | None = None,
        max_world_fraction: float | None = None,
        max_gaussians: int | None = None,
        background: Sequence[float] | None = None,
        position_lr: tuple[float, float] | None = None,
        sh_lr: float | None = None,
        opacity_lr: float | None = None,
        scaling_lr: float | None = None,
        rotation_lr: float | None = None,
        exposure_lr: float | None = None,
        seed: int | None = None,
    ) -> TrainConfig: ...
    def as_dict(self) -> dict[str, Any]: ...
    def __copy__(self) -> TrainConfig: ...
    def __deepcopy__(self, memo: Any, /) -> TrainConfig: ...
    def __reduce__(self) -> tuple[partial[TrainConfig], tuple[()]]: ...
    def __eq__(self, other: object, /) -> bool: ...
    __hash__: ClassVar[None]  # type: ignore[assignment]
    iterations: int
    lambda_dssim: float
    lambda_depth: float
    lambda_pearson: float
    pseudo_every: int
    densify_from: int
    densify_until: int
    densify_every: int
    opacity_reset_every: int
    sh_increase_every: int
    grad_threshold: float
    percent_dense: float
    min_opacity: float
    max_screen_size: float
    max_world_fraction: float
    max_gaussians: int
    @property
    def background(self) -> list[float]: ...
    @background.setter
    def background(self, value: Sequence[float], /) -> None: ...
    position_lr: tuple[float, float]
    sh_lr: float
    opacity_lr: float
    scaling_lr: float
    rotation_lr: float
    exposure_lr: float
    seed: int

@final
class StepReport:
    """What one training iteration did."""

    @property
    def iteration(self) -> int: ...
    @property
    def view(self) -> int: ...
    @property
    def loss(self) -> float: ...
    @property
    def l1(self) -> float: ...
    @property
    def num_gaussians(self) -> int: ...
    @property
    def densified(self) -> tuple[int, int, int] | None:
        """(cloned, split, pruned) when the step densified."""
        ...
    @property
    def opacity_reset(self) -> bool: ...

@final
class Trainer:
    """Optimises a Gaussian map on training views, driven in chunks by `run`."""

    def __new__(
        cls,
        gaussians: Gaussians,
        views: Sequence[TrainView],
        pseudo_views: Sequence[PseudoTarget] | None = None,
        config: TrainConfig | None = None,
        *,
        start_iteration: int = 0,
        exposures: Sequence[tuple[float, float]] | None = None,
    ) -> Trainer: ...
    def run(self, n: int, callback: Callable[[StepReport], bool | None] | None = None) -> list[StepReport]:
        """Up to `n` iterations; `callback` returning False stops the chunk (raising stops and re-raises)."""
        ...
    @property
    def gaussians(self) -> Gaussians: ...
    @property
    def iteration(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def config(self) -> TrainConfig: ...
    @property
    def extent(self) -> float: ...
    @property
    def exposures(self) -> list[tuple[float, float]] | None:
        """Each training view's exposure (a, b), or None when exposure compensation is off."""
        ...

def make_pseudo_views(
    poses: Sequence[npt.ArrayLike], k: int
) -> list[tuple[list[list[float]], int, int, float]]:
    """Pseudo-view poses along the shortest path through the poses: (cam_from_world [4,4], from, to, alpha)."""
    ...

def psnr(image: npt.ArrayLike, reference: npt.ArrayLike) -> float:
    """PSNR (dB) of an image in [0, 1] (clamped) against a reference of the same shape."""
    ...

# Multi-view-stereo depth prior (crates/logs-py/src/mvs.rs over logs_core::mvs). Images are [H,W] grey or
# [H,W,3] colour float32 of their camera's size; poses are cam_from_world [4,4]; depth is float32 camera z in
# the poses' units (0 = none), confidence float32 in [0,1] (0 where there is no depth). Options left at None
# take the core's defaults: num_planes 96, window 7, best_k 2, min_texture 0.005, min_ncc 0.3;
# max_relative_depth_error 0.02, max_reprojection_error 2.0 px, min_consistent_views 1, min_support 3,
# support_relative_depth 0.05.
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

@final
class DepthViews:
    """Mapping views' depth [h,w] and unit normals [h,w,3] (float32, camera frame) at every `stride`-th pixel
    (`stride·i + stride // 2`) of their colour images, with those images' cameras and `cam_from_world` [4,4]."""

    def __new__(
        cls,
        depths: Sequence[npt.ArrayLike],
        normals: Sequence[npt.ArrayLike],
        cameras: Sequence[Camera],
        poses: Sequence[npt.ArrayLike],
        stride: int,
    ) -> DepthViews: ...
    def __len__(self) -> int: ...
    def align(
        self,
        points: npt.ArrayLike,
        cam_from_world: npt.ArrayLike,
        *,
        views: int,
        gates: Sequence[float],
        iterations_per_gate: int,
        min_correspondences: int,
        huber: float,
        converged_translation: float,
        converged_rotation: float,
    ) -> IcpResult:
        """Point-to-plane ICP of `points` [N,3] (the query's camera frame) from `cam_from_world` (logs_core::icp)."""

@final
class IcpResult:
    @property
    def status(self) -> str:
        """ "aligned", "too_little_overlap" or "too_few_correspondences"."""
    @property
    def found(self) -> int | None: ...
    @property
    def gate(self) -> float | None: ...
    @property
    def cam_from_world(self) -> npt.NDArray[np.float64]: ...
    @property
    def views(self) -> list[int]: ...
    @property
    def iterations(self) -> int: ...
    @property
    def correspondences(self) -> int: ...
    @property
    def rms_residual(self) -> float: ...
