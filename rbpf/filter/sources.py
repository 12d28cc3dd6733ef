"""External pose sources for PoseRBPF++ (paper, YCB-Video results: part of the particles are drawn around a
single-frame pose estimate each frame).

Convention:
    A source is called with the frame and (optionally) the 2D box of the target and returns an egocentric
    object-to-camera ``(R (3, 3), t (3,))`` as float tensors, or None when it has no estimate this frame.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from rbpf.camera import backproject, box_centre_and_size, depth_from_box_size, roi_boxes, translation_from_box
from rbpf.codebook import encode_images
from rbpf.frame import Frame
from rbpf.rotations import allocentric_to_egocentric
from rbpf.filter.observation import crop_rois, image_tensor

__all__ = ["PoseSource", "NoisyGroundTruthSource", "SingleFrameSource", "BoxLookup", "box_roi", "box_translation",
           "matched_box_translation", "box_depth_range"]


@runtime_checkable
class PoseSource(Protocol):
    """Anything that maps ``(frame, box)`` to an egocentric pose ``(R, t)`` or None."""

    def __call__(self, frame: Frame, box: Tensor | None) -> tuple[Tensor, Tensor] | None: ...


def _axis_angle(v: Tensor) -> Tensor:
    angle = v.norm()
    if angle < 1e-12:
        return torch.eye(3, dtype=v.dtype)
    k = v / angle
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=v.dtype)
    return torch.eye(3, dtype=v.dtype) + torch.sin(angle) * K + (1 - torch.cos(angle)) * (K @ K)


class NoisyGroundTruthSource:
    """Benchmark-only source: the annotated pose of ``obj_id`` with noise and dropout. The only place where
    ground truth may reach the filter, explicitly as an external estimate.

    Args:
        obj_id: which annotation of the frame to read.
        rotation_noise_deg: std of each rotation-vector component of the noise, degrees.
        translation_noise: std of the translation noise per axis, metres.
        dropout: probability of returning None in a frame.
        seed: seed of the source's own generator.
    """

    def __init__(self, obj_id: int, rotation_noise_deg: float = 10.0, translation_noise: float = 0.01,
                 dropout: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= dropout <= 1.0:
            raise ValueError(f"NoisyGroundTruthSource dropout must be in [0, 1], got {dropout}")
        self.obj_id = int(obj_id)
        self.rotation_noise = torch.deg2rad(torch.tensor(float(rotation_noise_deg), dtype=torch.float64))
        self.translation_noise = float(translation_noise)
        self.dropout = float(dropout)
        self.generator = torch.Generator().manual_seed(int(seed))

    def __call__(self, frame: Frame, box: Tensor | None = None) -> tuple[Tensor, Tensor] | None:
        ann = frame.annotation(self.obj_id)
        drop = torch.rand((), generator=self.generator, dtype=torch.float64) < self.dropout
        noise_r = torch.randn(3, generator=self.generator, dtype=torch.float64) * self.rotation_noise
        noise_t = torch.randn(3, generator=self.generator, dtype=torch.float64) * self.translation_noise
        if ann is None or drop:
            return None
        pose = torch.as_tensor(ann.pose, dtype=torch.float64)
        return (_axis_angle(noise_r) @ pose[:3, :3]).float(), (pose[:3, 3] + noise_t).float()


def resolve_box_fill(value: float | None, codebook, diameter: float | None = None, name: str | None = None) -> float:
    """The share of their side the codebook's views fill with the object's diameter (``view.fill`` at training:
    :attr:`rbpf.codebook.Codebook.view_fill`, or :meth:`~rbpf.codebook.CanonicalView.fill` of ``diameter`` when
    given); ``value``, when set, must equal it (or stands in for it with a codebook that did not keep the
    diameter). ``name``: the object's, for the error (default: the codebook's).

    Raises:
        ValueError: in one line, for a ``value`` outside (0, 1] or other than the views' fill, and for
            ``value=None`` with a codebook that did not keep the object's diameter.
    """
    fill = codebook.view_fill if diameter is None else codebook.view.fill(diameter)
    name = name or codebook.meta.get("object", "the object")
    if value is None:
        if fill is None:
            raise ValueError(f"the codebook of {name} predates its stored object "
                             f"diameter, so its views' fill is unknown: load it with rbpf.api.load_models (which "
                             f"knows the object), set filter.box_fill to the view.fill it was trained with (0.8 by "
                             f"default), or store it with python -m trainers.codebook action=evaluate")
        value = fill
    value = float(value)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"box_fill must be in (0, 1], got {value}")
    if fill is not None and abs(value - fill) > 1e-3 * fill:
        raise ValueError(f"filter.box_fill={value} but the codebook's views fill {fill:.4g} of their side with "
                         f"{name}'s diameter (view.fill at training): leave it unset (null) or set it to {fill:.4g}")
    return value


def box_roi(box: Tensor, fill: float) -> Tensor:
    """Square RoI around a 2D object box: same centre, side ``max(w, h) / fill`` (the codebook views fill
    ``fill`` of their side with the object's diameter).

    Shape: box (4,) → (1, 4)
    """
    centre, size = box_centre_and_size(box)
    half = 0.5 * size / fill
    return torch.stack((centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half))[None]


def box_translation(box: Tensor, K: Tensor, view, fill: float) -> Tensor:
    """Translation implied by a 2D box when no rotation is known: its centre back-projected at the depth
    where the object's diameter (``fill · view.size`` pixels at ``view.z0`` under focal ``view.focal``)
    spans ``max(w, h)`` pixels. A tight box is smaller than the projected diameter for most rotations, so
    this depth is an upper bound (15–30 % too far for typical views); prefer
    :func:`matched_box_translation` whenever a codebook bin is known.

    Shape: box (4,), K (3, 3) → (3,)
    """
    centre, size = box_centre_and_size(box)
    f = 0.5 * (K[0, 0] + K[1, 1])
    z = depth_from_box_size(size, view.z0, fill * view.size, f, view.focal)
    return backproject(centre, z, K)


def matched_box_translation(box: Tensor, K: Tensor, codebook, bins: Tensor, fill: float | None = None) -> Tensor:
    """Translation from a tight 2D box and the codebook bin(s) matched to it: the box of the matched view
    (stored with the codebook) sets the scale and the centre offset (:func:`rbpf.camera.translation_from_box`).
    Falls back to :func:`box_translation` (at ``fill``, None → :func:`resolve_box_fill`'s) for a codebook without
    view boxes.

    Shape: box (4,), K (3, 3), bins () or (N,) → (3,) or (N, 3)
    """
    view = codebook.view
    if codebook.boxes is None:
        t = box_translation(box, K, view, resolve_box_fill(fill, codebook))
        return t if bins.ndim == 0 else t.expand(len(bins), 3)
    ref = codebook.boxes.to(box.device)[bins]
    return translation_from_box(box.expand(ref.shape), K, ref, view.z0, view.focal, (view.size - 1) / 2)


def box_depth_range(box: Tensor, K: Tensor, codebook, fill: float | None = None,
                    margin: float = 0.05) -> tuple[float, float]:
    """The depths the object can have given its tight 2D box, over all rotations of the codebook (from the
    smallest and largest view-box diagonals), widened by ``margin``. Without view boxes: the diameter rule's
    depth is an upper bound, and the range reaches down to a third of it.

    Shape: box (4,), K (3, 3)
    """
    from rbpf.camera import depth_range_from_box

    view = codebook.view
    if codebook.boxes is None:
        z = float(box_translation(box, K, view, resolve_box_fill(fill, codebook))[2])
        return z / 3.0, z * (1.0 + margin)
    return depth_range_from_box(box, K, codebook.diagonal_range, view.z0, view.focal, margin)


class BoxLookup:
    """The single-frame auto-encoder lookup at a 2D box, shared by the ``single_frame`` baseline and the
    PoseRBPF++ single-frame source: crop a square RoI around the box (side ``max(w, h) / fill``), encode,
    match the codebook, translation from the box of the matched view; then ``refine`` times re-crop the RoI
    a particle at that translation would see (side ∝ z0/z, so the crop has the codebook's scale) and match
    again.

    Args:
        encoder: object with ``.encode(x)``.
        codebook: :class:`rbpf.codebook.Codebook`.
        fill: share of the RoI side covered by the object's diameter in the codebook views (None → the
            codebook's, :func:`resolve_box_fill`).
        bf16: bf16 autocast for the encoder.
        device: where to compute.
        refine: re-crop passes at the estimated translation.

    Returns (call): similarities (M,), best bin (), translation (3,) of the last pass.
    """

    def __init__(self, encoder, codebook, fill: float | None = None, bf16: bool = True, device="cpu",
                 refine: int = 1) -> None:
        fill = resolve_box_fill(fill, codebook)
        if refine < 0:
            raise ValueError(f"lookup refine passes must be >= 0, got {refine}")
        self.encoder, self.codebook, self.fill, self.bf16 = encoder, codebook, float(fill), bool(bf16)
        self.device, self.refine = torch.device(device), int(refine)

    def similarities(self, image: Tensor, rois: Tensor) -> Tensor:
        """Codebook similarities of RoIs. Shape: image (C, H, W); rois (N, 4) → (N, M)"""
        crops = crop_rois(image, rois, self.codebook.view.size)
        return self.codebook.similarity(encode_images(self.encoder, crops, self.device, autocast=self.bf16))

    def __call__(self, image: Tensor, box: Tensor, K: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        view = self.codebook.view
        sims = self.similarities(image, box_roi(box, self.fill))[0]
        best = sims.argmax()
        t = matched_box_translation(box, K, self.codebook, best, self.fill)
        for _ in range(self.refine):
            sims = self.similarities(image, roi_boxes(t[None], K, view.z0, view.size, view.focal))[0]
            best = sims.argmax()
            t = matched_box_translation(box, K, self.codebook, best, self.fill)
        return sims, best, t


class SingleFrameSource:
    """The auto-encoder's single-frame estimate at the box (:class:`BoxLookup`, same arguments), converted to
    egocentric."""

    def __init__(self, encoder, codebook, fill: float | None = None, bf16: bool = True, device="cpu") -> None:
        self.lookup = BoxLookup(encoder, codebook, fill, bf16, device)
        self.device = self.lookup.device
        self._rotations = codebook.grid.matrices(torch.float32, self.device)

    def __call__(self, frame: Frame, box: Tensor | None) -> tuple[Tensor, Tensor] | None:
        if box is None:
            return None
        box = torch.as_tensor(box, dtype=torch.float32, device=self.device).reshape(4)
        K = frame.intrinsics.tensor(torch.float32, self.device)
        _, best, t = self.lookup(image_tensor(frame.image, self.device), box, K)
        return allocentric_to_egocentric(self._rotations[best], t), t
