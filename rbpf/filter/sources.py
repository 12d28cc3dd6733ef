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

from rbpf.camera import backproject, box_centre_and_size, depth_from_box_size
from rbpf.codebook import encode_images
from rbpf.frame import Frame
from rbpf.rotations import allocentric_to_egocentric
from rbpf.filter.observation import crop_rois, image_tensor

__all__ = ["PoseSource", "NoisyGroundTruthSource", "SingleFrameSource", "box_roi", "box_translation"]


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


def box_roi(box: Tensor, fill: float) -> Tensor:
    """Square RoI around a 2D object box: same centre, side ``max(w, h) / fill`` (the codebook views fill
    ``fill`` of their side with the object's diameter).

    Shape: box (4,) → (1, 4)
    """
    centre, size = box_centre_and_size(box)
    half = 0.5 * size / fill
    return torch.stack((centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half))[None]


def box_translation(box: Tensor, K: Tensor, view, fill: float) -> Tensor:
    """Translation implied by a 2D box: its centre back-projected at the depth where the object's diameter
    (``fill · view.size`` pixels at ``view.z0`` under focal ``view.focal``) spans ``max(w, h)`` pixels.

    Shape: box (4,), K (3, 3) → (3,)
    """
    centre, size = box_centre_and_size(box)
    f = 0.5 * (K[0, 0] + K[1, 1])
    z = depth_from_box_size(size, view.z0, fill * view.size, f, view.focal)
    return backproject(centre, z, K)


class SingleFrameSource:
    """The auto-encoder's single-frame estimate at the box: encode the box RoI, take the best codebook bin
    (allocentric), translation from the box (:func:`box_translation`), converted to egocentric.

    Args:
        encoder: object with ``.encode(x)``.
        codebook: :class:`rbpf.codebook.Codebook`.
        fill: share of the RoI side covered by the object's diameter in the codebook views.
        bf16: bf16 autocast for the encoder.
        device: where to compute.
    """

    def __init__(self, encoder, codebook, fill: float = 0.8, bf16: bool = True, device="cpu") -> None:
        self.encoder, self.codebook, self.fill, self.bf16 = encoder, codebook, float(fill), bool(bf16)
        self.device = torch.device(device)
        self._rotations = codebook.grid.matrices(torch.float32, self.device)

    def __call__(self, frame: Frame, box: Tensor | None) -> tuple[Tensor, Tensor] | None:
        if box is None:
            return None
        box = torch.as_tensor(box, dtype=torch.float32, device=self.device)
        K = frame.intrinsics.tensor(torch.float32, self.device)
        roi = crop_rois(image_tensor(frame.image, self.device), box_roi(box, self.fill), self.codebook.view.size)
        code = encode_images(self.encoder, roi, self.device, autocast=self.bf16)
        best = self.codebook.similarity(code).argmax(dim=1)[0]
        t = box_translation(box, K, self.codebook.view, self.fill)
        return allocentric_to_egocentric(self._rotations[best], t), t
