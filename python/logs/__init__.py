"""logs: visual localization on a Gaussian-splatting map, fast on an ordinary CPU.

Conventions (the same everywhere in the package):
- Poses are ``a_from_b`` 4x4 float64 matrices; the stored pose is ``cam_from_world`` (world to camera).
- Camera axes are OpenCV's: x right, y down, z forward. Pixel centres sit at +0.5 (COLMAP convention).
- Quaternions are wxyz in every public API.
"""

from __future__ import annotations

__version__ = "0.1.0"
