"""The filter variants as observation models composed into :class:`rbpf.filter.PoseRBPF` (one protocol, one small
class each; the RGB codebook likelihood is the filter's own and every variant builds on it):

- ``rgb``: nothing added;
- ``rgbd``: :class:`DepthLikelihood` — each particle's depth rendered at its most likely rotation, compared with
  the measured depth (paper, RGB-D extension), and half of the initial depths around the depth in the box;
- ``gt_box``: :class:`BoxTranslation` — the translation read from the frame's 2D box through the current
  rotation estimate's view box, every frame (the paper's ground-truth-box experiment);
- ``plusplus``: :class:`PoseInjection` — part of the particles redrawn around an external pose (PoseRBPF++).

A model sees the filter (its state, grid, buffers and timers): the variants are the filter's own parts, kept
apart so that each reads on its own and a new one is a new class, not a new branch.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torch import Tensor

from rbpf.frame import Frame
from rbpf.rotations import allocentric_to_egocentric, egocentric_to_allocentric
from rbpf.filter.estimate import rotation_summary
from rbpf.filter.motion import rotation_prior_blur
from rbpf.filter.observation import crop_rois, depth_likelihood, free_space_violation, image_tensor
from rbpf.filter.sources import box_depth_range, matched_box_translation

__all__ = ["ObservationModel", "DepthLikelihood", "BoxTranslation", "PoseInjection", "observation_models",
           "check_depth_unit", "DEPTH_UNIT_TOLERANCE"]

log = logging.getLogger(__name__)


class ObservationModel:
    """What a variant adds to the RGB filter; every hook defaults to nothing.

    Attributes:
        box_every_frame: the variant needs the 2D box of every frame (no box → no estimate).
        wants_box: :meth:`propose` receives the frame's box.
        needs_best_bins: :meth:`likelihood` needs each particle's most likely rotation bin.
        shared_translation: after :meth:`propose` every particle has the same translation, so the update crops,
            encodes and matches one RoI for all of them (the same likelihoods as N identical RoIs).
        needs_depth: every frame must carry depth (checked from the first one on).
    """

    box_every_frame = False
    wants_box = False
    needs_best_bins = False
    shared_translation = False
    needs_depth = False

    def depth_prior(self, filt, frame: Frame, box: Tensor) -> tuple[float, float] | None:
        """A measured depth range ``(near quantile, median)`` in the box for the initial hypotheses, or None."""
        return None

    def propose(self, filt, frame: Frame, box, K: Tensor) -> None:
        """Move particles before the observation (after the motion prior)."""

    def likelihood(self, filt, frame: Frame, boxes: Tensor, best_bins: Tensor | None, K: Tensor, t0: float,
                   translations: Tensor | None = None, initializing: bool = False) -> Tensor | None:
        """A per-particle likelihood multiplying the RGB one (``translations``: the hypotheses being scored,
        default the particles), or None.

        Shape: boxes (N, 4), best_bins (N,) → (N,)
        """
        return None

    def contradiction(self, weights: Tensor) -> float | None:
        """How strongly the last update's measurement contradicts the particles, weighted by ``weights`` (0 … 1),
        or None when the model measures nothing of the kind (see ``FilterConfig.depth_check``)."""
        return None


def _check_observed_depth(observed: Tensor, im_id: int) -> bool:
    """Warn once per run when the depth in the particles' RoIs is missing or implausible (rgbd then silently
    degrades to rgb: the depth likelihood is flat). Returns True once it has warned (no further checks)."""
    valid = observed[observed > 0]
    if valid.numel() < 0.01 * observed.numel():
        log.warning("rgbd: image %d has no valid depth in the object's region (%.1f %% of RoI pixels): the depth "
                    "likelihood is flat there and the filter tracks on RGB alone; check the depth images",
                    im_id, 100.0 * valid.numel() / max(observed.numel(), 1))
        return True
    mean = float(valid.mean())
    if not 0.05 <= mean <= 20.0:
        log.warning("rgbd: mean depth in the object's region of image %d is %.3g m, outside 0.05-20 m: is the "
                    "depth in millimetres (set its depth scale) or in the wrong unit?", im_id, mean)
        return True
    return False


#: How far beyond the depths a box allows (:func:`~rbpf.filter.sources.box_depth_range`) the depth measured in it
#: may lie before :func:`check_depth_unit` warns: a factor of 2 either way (a depth image in another unit is off
#: by 10× or 1000×; an occluder in front of the object by less).
DEPTH_UNIT_TOLERANCE = 2.0


def check_depth_unit(measured: float, box_range: tuple[float, float], im_id: int) -> bool:
    """Warn when the depth measured in the object's box (its median, metres) lies outside the depths the box's
    size allows for the object (``box_range``, any rotation) by more than :data:`DEPTH_UNIT_TOLERANCE` either
    way: a depth image in another unit (e.g. 0.1 mm PNGs read as millimetres: 10× too far), which the 0.05–20 m
    plausibility check of :func:`_check_observed_depth` cannot tell. Returns True when it warned."""
    lo, hi = box_range
    if lo / DEPTH_UNIT_TOLERANCE <= measured <= hi * DEPTH_UNIT_TOLERANCE:
        return False
    log.warning("rgbd: the depth in the object's box of image %d reads %.3g m, but the box's size puts the object "
                "at %.3g-%.3g m (%.1f× %s): is the depth image in another unit? (its scale: data.depth_scale of "
                "a video or image folder, e.g. 0.0001 for 0.1 mm PNGs; scene_camera.json's depth_scale, in mm, of "
                "a BOP scene; metres in the Python API), or is something in front of the object in the box?",
                im_id, measured, lo, hi,
                measured / hi if measured > hi else lo / measured, "too far" if measured > hi else "too near")
    return True


class DepthLikelihood(ObservationModel):
    """RGB-D: depth rendered at each particle's most likely rotation vs the measured depth
    (:func:`rbpf.filter.observation.depth_likelihood`); warns once when the measured depth is missing or in
    the wrong unit.

    Args:
        renderer: callable ``(R (N,3,3), t (N,3), [Intrinsics]) → depth (N, h, w)``.
    """

    needs_best_bins = True
    needs_depth = True

    def __init__(self, renderer) -> None:
        if renderer is None:
            raise ValueError("filter variant 'rgbd' needs a depth_renderer")
        self.renderer, self.checked, self.unit_checked = renderer, False, False
        self._violation: Tensor | None = None  # the particles' free-space violation in the last update

    def depth_prior(self, filt, frame: Frame, box: Tensor) -> tuple[float, float] | None:
        """10th and 50th percentile of the valid (> 0) depth in the central half of the box, or None. The first
        one of a run is checked against the depths the box allows (:func:`check_depth_unit`)."""
        if frame.depth is None:
            return None
        depth = np.asarray(frame.depth)
        x0, y0, x1, y1 = box.tolist()
        cx, cy, hw, hh = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.25 * (x1 - x0), 0.25 * (y1 - y0)
        H, W = depth.shape[:2]
        r0, r1 = max(int(cy - hh), 0), min(int(np.ceil(cy + hh)) + 1, H)
        c0, c1 = max(int(cx - hw), 0), min(int(np.ceil(cx + hw)) + 1, W)
        patch = depth[r0:r1, c0:c1]
        valid = patch[np.isfinite(patch) & (patch > 0)]
        if valid.size < 10:
            return None
        prior = float(np.quantile(valid, 0.1)), float(np.median(valid))
        if not self.unit_checked:
            self.unit_checked = True
            K = frame.intrinsics.tensor(torch.float32, box.device)
            check_depth_unit(prior[1], box_depth_range(box, K, filt.codebook, filt.box_fill), frame.im_id)
        return prior

    def likelihood(self, filt, frame, boxes, best_bins, K, t0, translations=None, initializing=False):
        if frame.depth is None:
            if initializing:
                return None
            raise ValueError("filter variant 'rgbd' needs frames with depth")
        cfg = filt.config
        translations = filt.state.translations if translations is None else translations
        R = allocentric_to_egocentric(filt.rotations[best_bins], translations)
        intrinsics = [frame.intrinsics.crop(b.tolist(), cfg.depth_size) for b in boxes.cpu()]
        rendered = self.renderer(R, translations, intrinsics).to(filt.device).float()
        t0 = filt._tick("depth_render", t0)
        observed = crop_rois(image_tensor(frame.depth, filt.device), boxes, cfg.depth_size, mode="nearest")[:, 0]
        if not self.checked:
            self.checked = _check_observed_depth(observed, frame.im_id)
        lik, _, _, _ = depth_likelihood(rendered, observed, cfg.depth_margin, cfg.depth_tau, cfg.depth_sigma)
        if not initializing and cfg.depth_check is not None:
            self._violation = free_space_violation(rendered, observed, cfg.depth_tau)
        filt._tick("depth_likelihood", t0)
        return lik

    def contradiction(self, weights: Tensor) -> float | None:
        """The weighted free-space violation of the last update's particles
        (:func:`~rbpf.filter.observation.free_space_violation`), None before the first update."""
        if self._violation is None:
            return None
        return float((weights.double() * self._violation.double()).sum() / weights.double().sum())


class BoxTranslation(ObservationModel):
    """``gt_box``: every particle's translation from the frame's 2D box and the view box of the current
    rotation estimate's bin (:func:`rbpf.filter.sources.matched_box_translation`)."""

    box_every_frame = True
    wants_box = True
    shared_translation = True

    def propose(self, filt, frame, box, K):
        if box is None:
            raise ValueError("filter variant 'gt_box' needs the 2D box of every frame")
        filt.state.translations[:] = matched_box_translation(filt._box(box, frame), K, filt.codebook,
                                                             self._estimate_bin(filt), filt.box_fill)

    @staticmethod
    def _estimate_bin(filt) -> Tensor:
        """The allocentric grid bin of the current rotation estimate (its view gives the box's scale)."""
        st = filt.state
        if filt._previous_R is None:  # (no estimate yet) the blurred priors: predict() spent the distributions
            return rotation_summary(filt._prior[: filt._prior_rows]).argmax()
        bin_, _ = filt.grid.nearest(egocentric_to_allocentric(filt._previous_R.float(), st.mean.float())[None])
        return bin_.reshape(()).to(filt.device)


class PoseInjection(ObservationModel):
    """PoseRBPF++: redraw ``plusplus_fraction`` of the particles around an external pose (translation noise
    ``plusplus_translation_sigma``, rotation prior = the blurred grid bin of the pose).

    Args:
        source: a :class:`rbpf.filter.sources.PoseSource` ``(frame, box) → (R, t) | None``.
    """

    wants_box = True

    def __init__(self, source) -> None:
        if source is None:
            raise ValueError("filter variant 'plusplus' needs a pose_source")
        self.source = source

    def propose(self, filt, frame, box, K):
        cfg, st = filt.config, filt.state
        pose = self.source(frame, None if box is None else filt._box(box, frame))
        k = int(round(cfg.plusplus_fraction * st.num_particles))
        if pose is None or k == 0:
            return
        R, t = (p.to(filt.device, torch.float32) for p in pose)
        chosen = torch.randperm(st.num_particles, generator=filt.generator)[:k].to(filt.device)
        sigma = torch.tensor(cfg.plusplus_translation_sigma, device=filt.device)
        st.translations[chosen] = t + filt._randn(k, 3) * sigma
        seed_bin, _ = filt.grid.nearest(egocentric_to_allocentric(R, t)[None])
        row = filt._prior_rows
        one_hot = torch.zeros(1, filt.grid.size, device=filt.device)
        one_hot[0, seed_bin.to(filt.device)] = 1.0
        rotation_prior_blur(one_hot, filt.blur, out=filt._prior[row:row + 1])
        filt._prior_index[chosen] = row
        filt._prior_rows = row + 1
        if not cfg.resample_every_frame:  # the redrawn particles start afresh, not at the weights they replace
            st.weights[chosen] = 1.0 / st.num_particles
            st.weights = st.weights / st.weights.sum()


def observation_models(variant: str, depth_renderer=None, pose_source=None) -> list[ObservationModel]:
    """The models a variant composes (``rgb``: none)."""
    return {"rgb": lambda: [], "rgbd": lambda: [DepthLikelihood(depth_renderer)],
            "gt_box": lambda: [BoxTranslation()], "plusplus": lambda: [PoseInjection(pose_source)]}[variant]()
