"""Single-frame baseline (the auto-encoder without a temporal filter, as in Sundermeyer et al.): each frame,
encode the RoI of the 2D box, look the code up in the codebook and take the best bin; translation from the
box size. The ``single_frame`` variant of the tracking entry point and its ablations.

Convention:
    Same pose convention as :class:`rbpf.filter.PoseRBPF` (egocentric object-to-camera ``(R, t)``, metres);
    the returned distribution is the rotation likelihood of the RoI over the allocentric grid bins
    (normalised), so that rotation-coverage curves can be computed as for the filter. No box → no estimate.
"""

from __future__ import annotations

import time

import torch
from torch import Tensor

from rbpf.codebook import encode_images
from rbpf.frame import Frame
from rbpf.rotations import allocentric_to_egocentric
from rbpf.filter.estimate import Estimate, summary_entropy
from rbpf.filter.observation import crop_rois, image_tensor, rotation_likelihood
from rbpf.filter.sources import box_roi, box_translation

__all__ = ["SingleFrameEstimator"]


class SingleFrameEstimator:
    """Per-frame codebook lookup at a 2D box; the interface of :meth:`rbpf.filter.PoseRBPF.step`.

    Args:
        encoder: the auto-encoder (``.encode(x)``).
        codebook: :class:`rbpf.codebook.Codebook`.
        similarity_sigma: std of the rotation likelihood (only shapes the returned distribution).
        lost_threshold: a frame whose best similarity is below this is flagged lost.
        box_fill: share of the codebook RoI side covered by the object's diameter (see :func:`box_roi`).
        bf16: bf16 autocast for the encoder.
        device: where to compute.
    """

    def __init__(self, encoder, codebook, similarity_sigma: float = 0.05, lost_threshold: float = 0.5,
                 box_fill: float = 0.8, bf16: bool = True, device="cpu") -> None:
        if not 0.0 < box_fill <= 1.0:
            raise ValueError(f"single-frame box_fill must be in (0, 1], got {box_fill}")
        self.device = torch.device(device)
        self.encoder = encoder.to(self.device).eval()
        self.codebook, self.grid = codebook, codebook.grid
        self.sigma, self.lost_threshold = float(similarity_sigma), float(lost_threshold)
        self.fill, self.bf16 = float(box_fill), bool(bf16)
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
        box = torch.as_tensor(box, dtype=torch.float32, device=self.device).reshape(4)
        K = frame.intrinsics.tensor(torch.float32, self.device)
        roi = crop_rois(image_tensor(frame.image, self.device), box_roi(box, self.fill), self.codebook.view.size)
        t1 = time.perf_counter()
        code = encode_images(self.encoder, roi, self.device, autocast=self.bf16)
        t2 = time.perf_counter()
        sims = self.codebook.similarity(code)
        t3 = time.perf_counter()
        lik, _, best_bin, top = rotation_likelihood(sims, self.sigma)
        t = box_translation(box, K, self.codebook.view, self.fill)
        R = allocentric_to_egocentric(self.rotations[best_bin[0]], t)
        self.distribution = lik[0] / lik[0].sum()
        self.lost = bool(top < self.lost_threshold)
        t4 = time.perf_counter()
        diag = {"ess": 1.0, "max_similarity": float(top), "initialized": True, "lost": self.lost, "unique": 1,
                "entropy": float(summary_entropy(self.distribution)),
                "timings": {"crop": t1 - t0, "encode": t2 - t1, "match": t3 - t2, "estimate": t4 - t3}}
        return Estimate(R, t, self.lost, diag)
