"""One observed camera frame and its annotations, as every reader yields and the filter consumes.

Convention:
    Images are ``(H, W, 3)`` uint8 RGB; depth is ``(H, W)`` float32 metres with 0 where missing; poses are
    object-to-camera 4×4 matrices in the OpenCV frame (metres); boxes are ``(x0, y0, x1, y1)`` in continuous
    pixel coordinates (see :mod:`rbpf.camera`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from rbpf.camera import Intrinsics

__all__ = ["Frame", "ObjectAnnotation", "clean_depth"]

log = logging.getLogger(__name__)
_WARNED_PRINCIPAL: set[tuple] = set()


def clean_depth(depth: np.ndarray, where: str = "Frame.depth") -> np.ndarray:
    """Depth as float32 metres with every invalid reading (0, NaN, ±inf, negative) set to 0 = missing.

    Real sensors mark missing depth in all of these ways; downstream code then needs one test (``> 0``).
    Integer depth is refused: it is raw sensor units (e.g. uint16 millimetres) that must be scaled first.

    Shape: (H, W) → (H, W) float32
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{where} must be (H, W) metres, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"{where} must be float metres, got {depth.dtype} (raw sensor units?): multiply by the "
                         "depth scale (e.g. 0.001 for millimetres) first")
    depth = depth.astype(np.float32, copy=False)
    bad = ~(np.isfinite(depth) & (depth > 0))
    if bad.any():
        depth = np.where(bad, np.float32(0), depth)
    return depth


@dataclass
class ObjectAnnotation:
    """Ground truth of one object instance in a frame.

    Args:
        obj_id: dataset object id (BOP ``obj_id``; YCB-Video class index, 1-based).
        pose: object-to-camera transform.
        box: 2D box of the object (visible or full extent, as the dataset gives it), or None.
        visib_fract: visible fraction of the object's silhouette in ``[0, 1]``, or None when unknown.
        mask: boolean visible mask, or None.

    Shape: pose (4, 4) float64; box (4,); mask (H, W) bool
    """

    obj_id: int
    pose: np.ndarray
    box: np.ndarray | None = None
    visib_fract: float | None = None
    mask: np.ndarray | None = None


@dataclass
class Frame:
    """An RGB(-D) image with its intrinsics and, when known, per-object ground truth.

    Shape: image (H, W, 3) uint8; depth (H, W) float32 metres, 0 = missing
    """

    image: np.ndarray
    intrinsics: Intrinsics
    depth: np.ndarray | None = None
    objects: list[ObjectAnnotation] = field(default_factory=list)
    scene_id: int = 0
    im_id: int = 0

    def __post_init__(self) -> None:
        """Check the image, intrinsics and depth; invalid depth readings (NaN, inf, < 0) become 0 (missing)."""
        self.image = np.asarray(self.image)
        h, w = self.image.shape[:2]
        if self.image.ndim != 3 or self.image.shape[2] != 3:
            raise ValueError(f"Frame.image must be (H, W, 3) RGB, got shape {self.image.shape}")
        if self.image.dtype != np.uint8:
            raise ValueError(f"Frame.image must be uint8 RGB in 0..255, got {self.image.dtype}: convert it first "
                             "(float in [0, 1]: (image * 255).round().astype(np.uint8); uint16: image >> 8)")
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"Frame.image is {w}x{h} but intrinsics are for {self.intrinsics.width}x{self.intrinsics.height}"
            )
        _check_principal_point(self.intrinsics)
        if self.depth is not None:
            if np.shape(self.depth) != (h, w):
                raise ValueError(f"Frame.depth must be ({h}, {w}) to match the image, got {np.shape(self.depth)}")
            self.depth = clean_depth(self.depth)

    def annotation(self, obj_id: int) -> ObjectAnnotation | None:
        """The first annotation of ``obj_id`` in this frame, or None when the object is not annotated."""
        return next((a for a in self.objects if a.obj_id == obj_id), None)


def _check_principal_point(K: Intrinsics) -> None:
    """The principal point must lie in the image (else the intrinsics are for another resolution); one warning
    per camera when it lies outside the image's central half (unusual for a real, uncropped camera)."""
    w, h = K.width, K.height
    if not (math.isfinite(K.cx) and math.isfinite(K.cy) and 0 <= K.cx <= w and 0 <= K.cy <= h):
        raise ValueError(f"intrinsics: principal point ({K.cx:g}, {K.cy:g}) lies outside the {w}x{h} image: are "
                         "cam_K / the intrinsics for another image size?")
    key = (K.fx, K.fy, K.cx, K.cy, w, h)
    if not (0.25 * w <= K.cx <= 0.75 * w and 0.25 * h <= K.cy <= 0.75 * h) and key not in _WARNED_PRINCIPAL:
        _WARNED_PRINCIPAL.add(key)
        log.warning("intrinsics: principal point (%g, %g) is far from the centre of the %dx%d image; check that the "
                    "intrinsics belong to this image size", K.cx, K.cy, w, h)
