"""Pinhole camera geometry: intrinsics, projection, back-projection and particle RoIs.

Convention:
    OpenCV camera frame (x right, y down, z forward), metres. Pixel coordinates are continuous with the
    centre of pixel (column i, row j) at (u, v) = (i, j); so a pixel spans [i - 0.5, i + 0.5]. A RoI box is
    ``(x0, y0, x1, y1)`` in the same continuous coordinates, edge to edge: a box of side L centred on
    (uc, vc) spans [uc - L/2, uc + L/2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "Intrinsics",
    "project",
    "backproject",
    "roi_side",
    "roi_boxes",
    "depth_from_box_size",
    "box_centre_and_size",
    "projected_boxes",
    "box_diagonal",
    "translation_from_box",
    "box_from_translation",
    "box_iou",
    "box_ious",
    "depth_range_from_box",
    "check_box",
]


@dataclass(frozen=True)
class Intrinsics:
    """OpenCV pinhole intrinsics of an image of ``width`` × ``height`` pixels.

    Convention: see the module docstring (pixel centres at integer coordinates).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            if not 0 < float(getattr(self, name)) < math.inf:
                raise ValueError(f"Intrinsics.{name} must be finite and > 0, got {getattr(self, name)}")
        for name in ("cx", "cy"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"Intrinsics.{name} must be finite, got {getattr(self, name)}")
        for name in ("width", "height"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"Intrinsics.{name} must be a positive integer, got {getattr(self, name)}")

    @classmethod
    def from_matrix(cls, K, width: int, height: int) -> "Intrinsics":
        """Build from a 3×3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.

        Raises:
            ValueError: not 3×3, or not of that form (a transposed matrix, e.g. MATLAB's, has ``cx, cy`` in its
                last row; a skew above 1e-6 · fx cannot be represented).
        """
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"intrinsic matrix must be 3x3, got shape {K.shape}")
        if not np.allclose(K[2], (0.0, 0.0, 1.0), rtol=0.0, atol=1e-9) or K[1, 0] != 0.0 \
                or abs(K[0, 1]) > 1e-6 * abs(K[0, 0]):
            hint = " (transposed? cx, cy belong in the last column)" if np.any(K[2, :2] != 0) else ""
            raise ValueError(f"intrinsic matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got "
                             f"{np.array2string(K, separator=', ').replace(chr(10), '')}{hint}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        """The 3×3 intrinsic matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def tensor(self, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
        """The 3×3 intrinsic matrix as a tensor."""
        return torch.as_tensor(self.K, dtype=dtype, device=device)

    def crop(self, box, out_width: int, out_height: int | None = None) -> "Intrinsics":
        """Intrinsics of the image obtained by resampling ``box`` to ``out_width`` × ``out_height``.

        Rendering with the returned intrinsics gives the same picture as rendering the full image and
        cropping/resizing ``box`` (up to resampling), at a fraction of the cost.

        Args:
            box: ``(x0, y0, x1, y1)`` continuous pixel coordinates, edge to edge.
            out_width, out_height: output size in pixels (square when ``out_height`` is omitted).
        """
        out_height = out_width if out_height is None else out_height
        x0, y0, x1, y1 = (float(b) for b in box)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"crop box must have x1 > x0 and y1 > y0, got {box}")
        sx, sy = out_width / (x1 - x0), out_height / (y1 - y0)
        return Intrinsics(
            self.fx * sx,
            self.fy * sy,
            (self.cx - x0) * sx - 0.5,
            (self.cy - y0) * sy - 0.5,
            int(out_width),
            int(out_height),
        )


def _K_parts(K: Tensor):
    return K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]


def project(points: Tensor, K: Tensor) -> Tensor:
    """Project camera-frame points to pixels, eq. (projection) of the paper: u = fx x/z + cx, v = fy y/z + cy.

    Args:
        points: camera-frame points in metres.
        K: intrinsic matrix, broadcastable to ``points[..., None, :]``.

    Returns:
        pixel coordinates (u, v).

    Shape: points (..., 3), K (3, 3) or (..., 3, 3) → (..., 2)
    """
    fx, fy, cx, cy = _K_parts(K)
    z = points[..., 2]
    return torch.stack((fx * points[..., 0] / z + cx, fy * points[..., 1] / z + cy), dim=-1)


def backproject(uv: Tensor, z: Tensor, K: Tensor) -> Tensor:
    """Inverse of :func:`project` for a given depth ``z`` (metres along the optical axis).

    Shape: uv (..., 2), z (...) → (..., 3)
    """
    fx, fy, cx, cy = _K_parts(K)
    z = torch.as_tensor(z, dtype=uv.dtype, device=uv.device)
    return torch.stack(((uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z.expand(uv.shape[:-1])), dim=-1)


def roi_side(z: Tensor, z0: float, side0: float, f: float | Tensor, f0: float) -> Tensor:
    """Side of a particle's square RoI in pixels: ``side0 · (z0 / z) · (f / f0)``.

    ``side0`` is the RoI side the auto-encoder was trained with at the canonical distance ``z0`` under the
    training focal length ``f0``; ``f`` is the focal length of the image being cropped. (The paper writes
    the ratio as z_k/z; the object's image shrinks as it recedes, so the side is proportional to z0/z.)

    Shape: z (...) → (...)
    """
    return side0 * (z0 / z) * (f / f0)


def roi_boxes(t: Tensor, K: Tensor, z0: float, side0: float, f0: float) -> Tensor:
    """Square RoI boxes of translation hypotheses: centre = projection of ``t``, side = :func:`roi_side`.

    Uses the mean of fx and fy as the focal length of the image.

    Returns:
        boxes ``(x0, y0, x1, y1)`` in continuous pixel coordinates.

    Shape: t (N, 3), K (3, 3) → (N, 4)
    """
    uv = project(t, K)
    f = 0.5 * (K[..., 0, 0] + K[..., 1, 1])
    half = 0.5 * roi_side(t[..., 2], z0, side0, f, f0)
    return torch.stack((uv[..., 0] - half, uv[..., 1] - half, uv[..., 0] + half, uv[..., 1] + half), dim=-1)


def box_centre_and_size(boxes: Tensor) -> tuple[Tensor, Tensor]:
    """Centre (u, v) and size ``max(w, h)`` of boxes ``(x0, y0, x1, y1)``.

    Shape: boxes (..., 4) → centre (..., 2), size (...)
    """
    centre = 0.5 * (boxes[..., :2] + boxes[..., 2:])
    size = torch.maximum(boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1])
    return centre, size


def depth_from_box_size(size: Tensor, z0: float, size0: float, f: float | Tensor, f0: float) -> Tensor:
    """Depth at which an object whose box side is ``size0`` pixels at ``z0`` (focal ``f0``) has side ``size``
    under focal length ``f``: ``z = z0 · (size0 / size) · (f / f0)``; the inverse of :func:`roi_side`.

    Shape: size (...) → (...)
    """
    return z0 * (size0 / size) * (f / f0)


def projected_boxes(points: Tensor, R: Tensor, t: Tensor, K: Tensor, chunk: int = 4096) -> Tensor:
    """Tight 2D boxes of an object's points seen at rotations ``R`` and translation ``t``: the extremes of
    the projected points (for a mesh, pass its convex-hull vertices: a silhouette's box is that of its
    extreme vertices).

    Returns:
        boxes ``(x0, y0, x1, y1)`` in continuous pixel coordinates.

    Shape: points (P, 3); R (M, 3, 3); t (3,) or (M, 3); K (3, 3) → (M, 4)
    """
    out = torch.empty(len(R), 4, dtype=R.dtype, device=R.device)
    t = torch.as_tensor(t, dtype=R.dtype, device=R.device).expand(len(R), 3)
    pts = points.to(R)
    for s in range(0, len(R), chunk):
        cam = torch.einsum("mij,pj->mpi", R[s:s + chunk], pts) + t[s:s + chunk, None]
        uv = project(cam, K.to(R))
        out[s:s + chunk, :2], out[s:s + chunk, 2:] = uv.amin(dim=1), uv.amax(dim=1)
    return out


def box_diagonal(boxes: Tensor) -> Tensor:
    """Length of the diagonal of boxes ``(x0, y0, x1, y1)``. Shape: (..., 4) → (...)"""
    return torch.hypot(boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1])


def translation_from_box(box: Tensor, K: Tensor, ref_box: Tensor, z0: float, f0: float, c0: float) -> Tensor:
    """Translation of an object from its tight 2D box, given the box ``ref_box`` the same view (rotation
    relative to the viewing ray) has in a reference camera at distance ``z0`` on the optical axis, focal
    ``f0`` and principal point ``(c0, c0)`` — the Augmented Autoencoder's rule with the box of the matched
    codebook view: the scale ``k`` is the ratio of the box diagonals, ``z = z0 · (f / f0) / k``, and the
    object origin projects to the box centre minus ``k`` times the reference box's centre offset.

    Exact for a pinhole camera when the object is on the optical axis; off axis the view changes by the
    ray rotation, a second-order effect in the field angle.

    Shape: box (..., 4); K (3, 3); ref_box (..., 4) → (..., 3)
    """
    fx, fy = K[..., 0, 0], K[..., 1, 1]
    f = 0.5 * (fx + fy)
    k = box_diagonal(box) / box_diagonal(ref_box)
    centre, ref_centre = 0.5 * (box[..., :2] + box[..., 2:]), 0.5 * (ref_box[..., :2] + ref_box[..., 2:])
    offset = (ref_centre - c0) * k[..., None] * torch.stack((fx / f, fy / f), -1)
    z = z0 * (f / f0) / k
    return backproject(centre - offset, z, K)


def box_from_translation(t: Tensor, K: Tensor, ref_box: Tensor, z0: float, f0: float, c0: float) -> Tensor:
    """The tight 2D box an object at translation ``t`` has, given the box ``ref_box`` of the same view in the
    reference camera (distance ``z0`` on the optical axis, focal ``f0``, principal point ``(c0, c0)``): the
    inverse of :func:`translation_from_box`, scale ``k = z0 · (f / f0) / z`` about the projection of ``t``.

    Shape: t (..., 3); K (3, 3); ref_box (..., 4) → (..., 4)
    """
    fx, fy = K[..., 0, 0], K[..., 1, 1]
    f = 0.5 * (fx + fy)
    k = (z0 * (f / f0) / t[..., 2])[..., None]
    axis = torch.stack((fx / f, fy / f), -1)
    uv = project(t, K)
    return torch.cat((uv + (ref_box[..., :2] - c0) * k * axis, uv + (ref_box[..., 2:] - c0) * k * axis), -1)


def box_iou(a, b) -> float:
    """Intersection over union of two ``(x0, y0, x1, y1)`` boxes (0 when either is empty); one pair of
    :func:`box_ious`."""
    a, b = (torch.as_tensor(x.detach().cpu() if isinstance(x, Tensor) else x, dtype=torch.float64) for x in (a, b))
    return float(box_ious(a, b))


def box_ious(a: Tensor, b: Tensor) -> Tensor:
    """:func:`box_iou` of many box pairs at once, broadcast (0 where both are empty).

    Shape: a (..., 4), b (..., 4) ``(x0, y0, x1, y1)`` → (...)
    """
    w = (torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0])).clamp(min=0)
    h = (torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1])).clamp(min=0)
    inter = w * h
    area = lambda x: (x[..., 2] - x[..., 0]).clamp(min=0) * (x[..., 3] - x[..., 1]).clamp(min=0)  # noqa: E731
    union = area(a) + area(b) - inter
    return torch.where(union > 0, inter / union.clamp(min=torch.finfo(union.dtype).tiny), torch.zeros_like(union))


def depth_range_from_box(box: Tensor, K: Tensor, diagonal_range: tuple[float, float], z0: float, f0: float,
                         margin: float = 0.05) -> tuple[float, float]:
    """Depths an object can have given its tight 2D box, over all its rotations: ``diagonal_range`` is the
    (min, max) box diagonal over the reference views (pixels, at ``z0`` under focal ``f0``); widened by
    ``margin`` on both sides for box noise.

    Shape: box (4,); K (3, 3)
    """
    f = 0.5 * float(K[0, 0] + K[1, 1])
    d = float(box_diagonal(box))
    lo, hi = diagonal_range
    return z0 * (f / f0) * lo / d * (1.0 - margin), z0 * (f / f0) * hi / d * (1.0 + margin)


def check_box(box, width: int, height: int, min_side: float = 1.0, where: str = "box") -> np.ndarray:
    """A 2D box as float64 ``(x0, y0, x1, y1)``, or a one-line ValueError naming ``where``: it must hold four
    finite numbers, be at least ``min_side`` pixels wide and high (a zero-area box puts the object at infinite
    depth) and overlap the ``width`` × ``height`` image.

    Shape: box (4,) → (4,)
    """
    if isinstance(box, Tensor):
        box = box.detach().cpu().numpy()
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.size != 4 or not np.isfinite(b).all():
        raise ValueError(f"{where} must be 4 finite numbers (x0, y0, x1, y1) in pixels, got {b.tolist()}")
    if b[2] - b[0] < min_side or b[3] - b[1] < min_side:
        raise ValueError(f"{where} must be at least {min_side:g} px wide and high with x1 > x0, y1 > y0, got "
                         f"{[round(v, 2) for v in b.tolist()]}")
    if b[2] <= -0.5 or b[3] <= -0.5 or b[0] >= width - 0.5 or b[1] >= height - 0.5:
        raise ValueError(f"{where} {[round(v, 2) for v in b.tolist()]} lies outside the {width}x{height} image")
    return b
