"""Loading a frame's pixels: colour as float32 RGB [H, W, 3] in [0, 1], depth as float32 metres [H, W].

Contract:
- `load_rgb(path, downscale=1)`: 8- or 16-bit, grey, RGB or RGBA files; RGBA is composited over a uniform
  `background` (default 1.0, white, the NeRF-synthetic convention). Returns float32 [H, W, 3] in [0, 1].
- `load_depth(path, depth_scale, downscale=1)`: a uint16 PNG (or any integer/float PNG/TIFF, or `.npy`) holding
  depth * `depth_scale` (7-Scenes: millimetres, depth_scale=1000). 0, 65535 (uint16) and non-finite values
  mean "no depth" and come out as 0. Returns float32 metres [H, W], 0 = invalid.
- `downscale` = N ≥ 1 resizes to (max(1, round(W / N)), max(1, round(H / N))), the same size as
  `Intrinsics.scaled(1 / N)`: colour with cv2.INTER_AREA, depth with cv2.INTER_NEAREST_EXACT (pixel-centre
  correct nearest neighbour, so invalid pixels never blend with valid ones).
- `load_frame_depth(frame, downscale=1)`: the frame's depth on the colour image's pixel grid at the colour
  image's (downscaled) size. A frame whose depth camera has intrinsics of its own (`Frame.depth_intrinsics`,
  e.g. 7-Scenes: depth at f = 585, colour at f = 525) is registered first (`register_depth`); otherwise a depth
  image of another size than the colour image is resized to it (nearest neighbour).
- `load_frame(frame, downscale=1)` → (rgb, depth or None, intrinsics scaled to match).
- `strip_image_suffix(name)`: frame name from an image file name (drops ``./`` and one known image suffix,
  including the 7-Scenes ``.color.png``/``.color.jpg``), e.g. ``frame-000020.color.jpg`` → ``frame-000020``.
- `decode_image(path, mode)`: the one image decoder. JPEGs are decoded strictly (simplejpeg / libjpeg-turbo with
  warnings as errors), so a truncated or corrupted JPEG is refused instead of coming out half grey; a PNG without
  its end chunk is refused as truncated; other formats go through OpenCV. EXIF orientation is never applied
  (pixels as stored, which is what the datasets' intrinsics describe).
- Depth files must be single-channel 16-bit integer images (PNG/TIFF, value = depth * `depth_scale`) or
  single-channel float arrays (`.npy`, 32-bit float TIFF); an 8-bit, multi-channel or JPEG depth file is
  refused (it would be read as nonsense millimetres).
Unreadable files raise DatasetError naming the file; missing files raise FileNotFoundError.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import simplejpeg

from ..errors import DatasetError, InputError
from ..fileio import read_bytes
from ..geometry import register_depth, scaled_size
from .base import Frame, Intrinsics

# Suffixes (lower case) recognised as image files.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")
# Compound suffixes tried first when turning a file name into a frame name (7-Scenes style).
_COMPOUND_SUFFIXES = (".color.png", ".color.jpg", ".color.jpeg")


def strip_image_suffix(name: str) -> str:
    """``./seq-01/frame-000000.color.png`` → ``seq-01/frame-000000``; names without a known suffix unchanged."""
    name = name.strip().replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    lower = name.lower()
    for suffix in _COMPOUND_SUFFIXES + IMAGE_SUFFIXES:
        if lower.endswith(suffix):
            return name[: -len(suffix)]
    return name


def _target_size(width: int, height: int, downscale: float) -> tuple[int, int]:
    if not downscale >= 1.0:
        raise InputError(f"downscale must be >= 1, got {downscale}")
    return scaled_size(width, height, 1.0 / downscale)


_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"
_CV2_MODES = {"unchanged": cv2.IMREAD_UNCHANGED, "grey": cv2.IMREAD_GRAYSCALE, "color": cv2.IMREAD_COLOR}


def image_kind(data: bytes) -> str:
    """ "jpeg", "png" or "other" from the file's first bytes (not its suffix)."""
    if data.startswith(_JPEG_MAGIC):
        return "jpeg"
    return "png" if data.startswith(_PNG_MAGIC) else "other"


def decode_image(path: Path, mode: str = "unchanged") -> np.ndarray:
    """Decode an image file: ``mode`` "unchanged" (as stored: [H, W] or [H, W, C] in BGR(A) order, 8/16-bit or
    float), "grey" (uint8 [H, W]) or "color" (uint8 BGR [H, W, 3]). Damaged files raise DatasetError."""
    path = Path(path)
    return _decode(read_bytes(path, "image file"), path, mode)


def _decode(data: bytes, path: Path, mode: str) -> np.ndarray:
    if mode not in _CV2_MODES:
        raise InputError(f"unknown image mode {mode!r}")
    if not data:
        raise DatasetError(f"{path}: the image file is empty")
    kind = image_kind(data)
    if kind == "jpeg":
        try:
            grey = mode == "grey" or (
                mode == "unchanged" and simplejpeg.decode_jpeg_header(data)[2] == "Gray"
            )
            image = simplejpeg.decode_jpeg(data, colorspace="GRAY" if grey else "BGR", strict=True)
        except ValueError as err:
            raise DatasetError(f"{path}: damaged JPEG, refused ({err})") from None
        return np.ascontiguousarray(image[:, :, 0]) if grey else image
    if kind == "png" and _PNG_END not in data[-64:]:
        raise DatasetError(f"{path}: truncated PNG (no end chunk), refused")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), _CV2_MODES[mode])
    if image is None:
        raise DatasetError(f"{path}: cannot decode the image (not an image file, or damaged)")
    return image


def load_rgb(path: Path, downscale: float = 1.0, background: float = 1.0) -> np.ndarray:
    """Colour image as float32 RGB [H, W, 3] in [0, 1], optionally downscaled by `downscale` (INTER_AREA)."""
    data = decode_image(path, "unchanged")
    if data.dtype == np.uint8:
        img = data.astype(np.float32) / 255.0
    elif data.dtype == np.uint16:
        img = data.astype(np.float32) / 65535.0
    elif data.dtype in (np.float32, np.float64):
        img = data.astype(np.float32)
    else:
        raise DatasetError(f"{path}: unsupported colour image dtype {data.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        alpha = img[:, :, 3:4]
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB) * alpha + background * (1.0 - alpha)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DatasetError(f"{path}: unsupported number of channels {img.shape[2]}")
    height, width = img.shape[:2]
    size = _target_size(width, height, downscale)
    if size != (width, height):
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(np.clip(img, 0.0, 1.0), dtype=np.float32)


def load_depth(path: Path, depth_scale: float, downscale: float = 1.0) -> np.ndarray:
    """Depth map as float32 metres [H, W] (0 = no depth), optionally downscaled (nearest neighbour)."""
    path = Path(path)
    if not depth_scale > 0:
        raise InputError(f"depth_scale must be positive, got {depth_scale}")
    if path.suffix.lower() == ".npy":
        if not path.is_file():
            raise FileNotFoundError(f"depth file not found: {path}")
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise DatasetError(f"{path}: cannot read the depth array ({e})") from None
        if not isinstance(raw, np.ndarray) or raw.dtype.kind not in "fiu":
            raise DatasetError(
                f"{path}: the depth array must hold numbers, got {getattr(raw, 'dtype', type(raw))}"
            )
    else:
        data = read_bytes(path, "depth file")
        if image_kind(data) == "jpeg":
            raise DatasetError(f"{path}: depth is a JPEG (lossy, 8-bit); depth must be a 16-bit PNG, refused")
        raw = _decode(data, path, "unchanged")
    raw = _check_depth_type(raw, path)
    invalid = ~np.isfinite(raw) if raw.dtype.kind == "f" else np.zeros(raw.shape, dtype=bool)
    if raw.dtype == np.uint16:
        invalid |= raw == 65535
    depth = np.where(invalid, 0.0, raw.astype(np.float64) / depth_scale).astype(np.float32)
    depth[depth < 0] = 0.0
    return downscale_depth(depth, downscale)


def _check_depth_type(raw: np.ndarray, path: Path) -> np.ndarray:
    """``raw`` as [H, W] when it is a depth image logs can read; DatasetError otherwise."""
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim != 2:
        raise DatasetError(
            f"{path}: depth must be a 2-D single-channel image, got shape {raw.shape}, refused"
        )
    if raw.dtype.kind == "f" or raw.dtype in (np.uint16, np.int16, np.uint32, np.int32):
        return raw
    raise DatasetError(
        f"{path}: depth is {raw.dtype} ({8 * raw.dtype.itemsize}-bit); depth must be 16-bit integer "
        f"(value = depth * scale, e.g. millimetres) or float, refused"
    )


def load_frame_depth(frame: Frame, downscale: float = 1.0) -> np.ndarray:
    """The frame's depth (float32 metres, 0 = none) on its colour image's grid, downscaled by `downscale`."""
    if frame.depth_path is None:
        raise InputError(f"{frame.name}: the frame has no depth")
    depth = load_depth(frame.depth_path, frame.depth_scale)
    color = frame.intrinsics
    if frame.depth_intrinsics is not None and frame.depth_intrinsics != color:
        try:
            depth = register_depth(depth, frame.depth_intrinsics, color)
        except DatasetError as e:
            raise DatasetError(f"{frame.depth_path}: {e}") from None
    elif depth.shape != (color.height, color.width):
        depth = cv2.resize(depth, (color.width, color.height), interpolation=cv2.INTER_NEAREST_EXACT)
    return downscale_depth(depth, downscale)


def downscale_depth(depth: np.ndarray, downscale: float) -> np.ndarray:
    """A depth map [H, W] downscaled by ``downscale`` (nearest neighbour: no depth mixed across edges), float32."""
    height, width = depth.shape
    size = _target_size(width, height, downscale)
    if size != (width, height):
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT)
    return np.ascontiguousarray(depth, dtype=np.float32)


def load_color(frame: Frame, downscale: float = 1.0) -> tuple[np.ndarray, Intrinsics]:
    """(rgb [H, W, 3], intrinsics of the returned image) of one frame, downscaled by `downscale`."""
    rgb = load_rgb(frame.image_path, downscale)
    intrinsics = frame.intrinsics
    height, width = rgb.shape[:2]
    if (width, height) != (intrinsics.width, intrinsics.height):
        intrinsics = intrinsics.scaled(1.0 / downscale)
        if (width, height) != (intrinsics.width, intrinsics.height):
            raise DatasetError(
                f"{frame.image_path}: image is {width}x{height} after downscale but the intrinsics say "
                f"{intrinsics.width}x{intrinsics.height}"
            )
    return rgb, intrinsics


def load_frame(frame: Frame, downscale: float = 1.0) -> tuple[np.ndarray, np.ndarray | None, Intrinsics]:
    """(rgb [H, W, 3], depth [H, W] metres or None, intrinsics of the returned images) of one frame."""
    rgb, intrinsics = load_color(frame, downscale)
    depth = None
    if frame.depth_path is not None:
        depth = load_frame_depth(frame, downscale)
        if depth.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{frame.depth_path}: depth is {depth.shape[::-1]} but the colour image {rgb.shape[1::-1]}"
            )
    return rgb, depth, intrinsics
