"""Single-frame baseline (the auto-encoder without a temporal filter, as in Sundermeyer et al.): each frame,
encode the RoI of the 2D box, look the code up in the codebook and take the best bin; translation from the
box and the matched view's box, then one re-crop at that translation (:class:`~rbpf.filter.sources.BoxLookup`). The ``single_frame`` variant of the tracking entry point and its ablations.

Convention:
    Same pose convention as :class:`rbpf.filter.PoseRBPF` (egocentric object-to-camera ``(R, t)``, metres);
    the returned distribution is the rotation likelihood of the RoI over the allocentric grid bins
    (normalised), so that rotation-coverage curves can be computed as for the filter. No box → no estimate.
"""

from __future__ import annotations

import time

import torch
from torch import Tensor

from rbpf.camera import check_box
from rbpf.frame import Frame
from rbpf.rotations import allocentric_to_egocentric
from rbpf.filter.estimate import Estimate, summary_entropy
from rbpf.filter.observation import image_tensor, rotation_likelihood
from rbpf.filter.rbpf import resolve_lost_threshold
from rbpf.filter.sources import BoxLookup, box_roi

__all__ = ["SingleFrameEstimator"]


class SingleFrameEstimator:
    """Per-frame codebook lookup at a 2D box; the interface of :meth:`rbpf.filter.PoseRBPF.step`.

    Args:
        encoder: the auto-encoder (``.encode(x)``).
        codebook: :class:`rbpf.codebook.Codebook`.
        similarity_sigma: std of the rotation likelihood (only shapes the returned distribution).
        lost_threshold: a frame whose best similarity is below this is flagged lost (None → the codebook's
            calibrated threshold, see :func:`rbpf.filter.rbpf.resolve_lost_threshold`).
        box_fill: share of the codebook RoI side covered by the object's diameter (see :func:`box_roi`; None →
            the codebook's, :func:`rbpf.filter.sources.resolve_box_fill`).
        bf16: bf16 autocast for the encoder.
        device: where to compute.
    """

    def __init__(self, encoder, codebook, similarity_sigma: float = 0.05, lost_threshold: float | None = None,
                 box_fill: float | None = None, bf16: bool = True, device="cpu") -> None:
        self.device = torch.device(device)
        self.encoder = encoder.to(self.device).eval()
        self.lookup = BoxLookup(self.encoder, codebook, box_fill, bf16, self.device)
        self.codebook, self.grid = codebook, codebook.grid
        self.sigma, self.lost_threshold = float(similarity_sigma), resolve_lost_threshold(lost_threshold, codebook)
        self.fill, self.bf16 = self.lookup.fill, bool(bf16)
        self.rotations = self.grid.matrices(torch.float32, self.device)
        self.distribution: Tensor | None = None
        self.lost = False

    @torch.no_grad()
    def step(self, frame: Frame, box) -> Estimate | None:
        """The estimate at ``box`` (None when there is no box: a detector miss).

        Shape: box (4,) ``(x0, y0, x1, y1)`` pixels or None
        """
        self.distribution = None
        if box is None:
            self.lost = True
            return None
        t0 = time.perf_counter()
        size = frame.intrinsics.width, frame.intrinsics.height
        box = torch.as_tensor(check_box(box, *size), dtype=torch.float32, device=self.device)
        K = frame.intrinsics.tensor(torch.float32, self.device)
        sims, best, t = self.lookup(image_tensor(frame.image, self.device), box, K)
        t1 = time.perf_counter()
        lik, _, _, top = rotation_likelihood(sims[None], self.sigma)
        R = allocentric_to_egocentric(self.rotations[best], t)
        self.distribution = lik[0] / lik[0].sum()
        self.lost = bool(top < self.lost_threshold)
        t2 = time.perf_counter()
        diag = {"ess": 1.0, "max_similarity": float(top), "initialized": False, "lost": self.lost, "unique": 1,
                "entropy": float(summary_entropy(self.distribution)),
                "timings": {"lookup": t1 - t0, "estimate": t2 - t1}}
        return Estimate(R, t, self.lost, diag)

    #: :class:`rbpf.tracking.Tracker`: no temporal state to (re-)start.
    temporal = False

    def rotation_summary(self) -> Tensor | None:
        """The last frame's rotation likelihood (normalised), or None without an estimate."""
        return self.distribution

    def particle_boxes(self, frame: Frame, box=None):
        """The RoI cropped at ``box`` (None without a box). Shape: → (1, 4) numpy"""
        return None if box is None else box_roi(torch.as_tensor(box, dtype=torch.float32), self.fill).numpy()
