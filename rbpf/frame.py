"""One observed camera frame and its annotations, as every reader yields and the filter consumes.

Convention:
    Images are ``(H, W, 3)`` uint8 RGB; depth is ``(H, W)`` float32 metres with 0 where missing; poses are
    object-to-camera 4×4 matrices in the OpenCV frame (metres); boxes are ``(x0, y0, x1, y1)`` in continuous
    pixel coordinates (see :mod:`rbpf.camera`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rbpf.camera import Intrinsics

__all__ = ["Frame", "ObjectAnnotation"]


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
        h, w = self.image.shape[:2]
        if self.image.ndim != 3 or self.image.shape[2] != 3:
            raise ValueError(f"Frame.image must be (H, W, 3) RGB, got shape {self.image.shape}")
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"Frame.image is {w}x{h} but intrinsics are for {self.intrinsics.width}x{self.intrinsics.height}"
            )
        if self.depth is not None and self.depth.shape != (h, w):
            raise ValueError(f"Frame.depth must be ({h}, {w}) to match the image, got {self.depth.shape}")

    def annotation(self, obj_id: int) -> ObjectAnnotation | None:
        """The first annotation of ``obj_id`` in this frame, or None when the object is not annotated."""
        return next((a for a in self.objects if a.obj_id == obj_id), None)
