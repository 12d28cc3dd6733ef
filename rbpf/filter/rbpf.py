"""PoseRBPF (paper, "Rao-Blackwellized Particle Filter Formulation" … "RGB-D Extension"): one filter class,
variants by config; filterpy-style ``predict`` / ``update`` / ``resample`` / ``estimate`` and ``step``.

Variants:
    ``rgb``       the paper's filter (codebook likelihoods only).
    ``rgbd``      × the depth likelihood of each particle rendered at its most likely rotation.
    ``plusplus``  PoseRBPF++: each frame ``plusplus_fraction`` of the particles are redrawn around an external
                  pose (a :class:`~rbpf.filter.sources.PoseSource`): translation + noise, rotation
                  distribution = the rotation prior blur of the bin nearest the external rotation.
    ``gt_box``    rotation tracked by the filter, translation from the given 2D box of every frame.

Convention:
    Randomness only from the filter's ``torch.Generator`` (CPU, seeded by ``seed``): same seed, same
    outputs. No ground truth enters the filter; external poses come only through a pose source.
    Initialisation: all N particles start at the best translation hypothesis with its rotation likelihood
    as their (shared) distribution; the first ``predict`` spreads them with the motion noise.
"""

from __future__ import annotations

import math
import numbers
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import Tensor

from rbpf.camera import (backproject, box_centre_and_size, box_from_translation, box_iou, box_ious, check_box,
                         roi_boxes)
from rbpf.codebook import encode_images
from rbpf.frame import Frame
from rbpf.filter.estimate import Estimate, mean_translation, rotation_estimate, rotation_summary, summary_entropy
from rbpf.filter.motion import constant_velocity_prior, rotation_blur_operators, rotation_prior_blur
from rbpf.filter.observation import (FusedEncoder, box_likelihood, crop_rois, gaussian_likelihood_, image_tensor,
                                     rotation_likelihood, rotation_posterior, translation_likelihood)
from rbpf.filter.resample import effective_sample_size, stratified_resample, systematic_resample
from rbpf.filter.sources import box_depth_range, matched_box_translation, resolve_box_fill
from rbpf.filter.state import ParticleState
from rbpf.filter.variants import observation_models
from rbpf.precision import compute_dtype, usable_device
from rbpf.rotations import egocentric_to_allocentric


__all__ = ["FilterConfig", "PoseRBPF", "VARIANTS", "resolve_lost_threshold", "FALLBACK_LOST_THRESHOLD"]

VARIANTS = ("rgb", "rgbd", "plusplus", "gt_box")
_RESAMPLERS = {"systematic": systematic_resample, "stratified": stratified_resample}
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
#: float32 elements of the filter's workspace (16 MB): the bfloat16 matmul's slice of bins, the posterior's
#: gathered priors, a slice of particles at a time
_CHUNK_ELEMENTS = 1 << 22
#: the most likely bins per initial hypothesis (``init_box_sigma``) or particle (``box_sigma``) whose view boxes
#: the box agreement weighs
BOX_BINS = 64



def _real(value) -> float:
    """``value`` as a float when it is a finite real number (not a string, not a bool), else NaN: every range
    check of :class:`FilterConfig` is written so that NaN fails it, which refuses ±inf, NaN and non-numbers."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return math.nan


def _count(value) -> int:
    """``value`` when it is an integer (not a bool), else 0 (which every ``>= 1`` check refuses)."""
    return int(value) if isinstance(value, numbers.Integral) and not isinstance(value, bool) else 0


def _floats(value):
    """A sequence of numbers as a tuple of floats; anything else (a scalar, a string, ``[a, 0, 0]``) unchanged, for
    its check to refuse in one line."""
    if isinstance(value, (str, bytes)):
        return value
    try:
        return tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return value


def _finite_tuple(value, n: int) -> bool:
    """``value`` is a tuple of ``n`` finite floats (as :func:`_floats` makes them)."""
    return isinstance(value, tuple) and len(value) == n and all(math.isfinite(v) for v in value)


def _shown(value) -> str:
    """``value`` for an error message: a list of floats, a scalar's repr, on one line."""
    return " ".join(repr(list(value) if isinstance(value, tuple) else value).split())


@dataclass
class FilterConfig:
    """Filter settings (degrees and metres as in the Hydra ``conf/filter`` files).

    Groups: variant/size (``variant``, ``num_particles``, ``seed``, ``device``); motion (``alpha``: the velocity
    factor α in [0, 1], ``translation_sigma`` m per axis, ``rotation_sigma_deg``, ``blur_truncate`` in σ); observation
    (``similarity_sigma``, ``bf16_encoder``, ``channels_last``, ``fused_encoder``: on CPU run an
    :class:`~rbpf.autoencoder.AutoEncoder` through :class:`~rbpf.filter.observation.FusedEncoder`,
    ``encoder_batch``: the most RoIs cropped and encoded at once, ``match_dtype``); resampling
    (``resample_method``, ``resample_every_frame``, ``ess_threshold`` · N); estimate and failure
    (``neighbourhood_deg``, ``lost_threshold`` on the max similarity, None → the object-specific threshold
    calibrated at training time and stored with the codebook; ``box_check_iou``: in a frame with a detector box,
    the estimate is also flagged lost when the box its pose projects to, from the matched view's box, overlaps
    the detector's by less than this IoU, None → no check; not for the variants that read a box every frame;
    ``depth_check``: ``rgbd`` only, in a frame with a detector box the estimate is also flagged lost when the
    particles' weighted share of rendered pixels in front of the measured depth by more than ``depth_tau``
    exceeds this, None → no check; ``redetect_every``: every this many frames with a detector box since the last
    (re-)start, the box's initial hypotheses are scored again beside the estimate's translation, and the
    estimate is flagged lost when the best of them beats it by more than ``redetect_gain`` (natural log of the
    score ratio; :meth:`PoseRBPF.redetection_gain`), None → never; not for the variants that read a box every
    frame);
    initialisation (``init_hypotheses``;
    ``init_depth``: ``'box'`` → depths over the range the box allows for any rotation of the object (from the
    codebook's view boxes; for ``rgbd`` with depth, half of them around the depth measured in the box instead),
    ``'range'`` → ``init_z_range`` m; ``init_depth_margin``; ``init_centre_jitter`` std as a share of the box
    size; ``init_box_sigma``: each hypothesis' score also × ``exp(−(1 − IoU)² / 2σ²)``, the IoU of the box it
    projects to with the start box, averaged over its likely views, None → the paper's codebook score alone);
    the box likelihood (``box_sigma``: in every frame with a detector box, each particle's weight also ×
    that factor under its rotation posterior, None → none, as in the paper; not for the variants that read a
    box every frame);
    RGB-D (``depth_size`` px, ``depth_margin`` m, ``depth_tau`` m, ``depth_sigma``); PoseRBPF++ (``plusplus_fraction``,
    ``plusplus_translation_sigma`` m); boxes (``box_fill``: share of the codebook RoI side covered by the
    object's diameter, None → the codebook's, ``view.fill`` at training: :func:`rbpf.filter.sources.resolve_box_fill`);
    ``sync_timings`` (synchronise CUDA per stage).
    """

    variant: str = "rgb"
    num_particles: int = 100
    seed: int = 0
    device: str = "cpu"
    alpha: float = 0.5
    translation_sigma: tuple = (0.01, 0.01, 0.02)
    rotation_sigma_deg: float = 5.0
    blur_truncate: float = 3.0
    similarity_sigma: float = 0.05
    bf16_encoder: bool = True
    channels_last: bool = True
    fused_encoder: bool = True
    encoder_batch: int = 16
    match_dtype: str = "float32"
    resample_method: str = "systematic"
    resample_every_frame: bool = True
    ess_threshold: float = 0.5
    neighbourhood_deg: float = 30.0
    lost_threshold: float | None = None
    box_check_iou: float | None = None
    depth_check: float | None = None
    redetect_every: int | None = None
    redetect_gain: float = 3.0
    init_hypotheses: int = 100
    init_depth: str = "box"
    init_depth_margin: float = 0.05
    init_z_range: tuple = (0.3, 1.5)
    init_centre_jitter: float = 0.05
    init_box_sigma: float | None = None
    box_sigma: float | None = None
    depth_size: int = 64
    depth_margin: float = 0.02
    depth_tau: float = 0.05
    depth_sigma: float = 0.1
    plusplus_fraction: float = 0.5
    plusplus_translation_sigma: tuple = (0.005, 0.005, 0.01)
    box_fill: float | None = None
    sync_timings: bool = True

    def __post_init__(self) -> None:
        self.translation_sigma = _floats(self.translation_sigma)
        self.plusplus_translation_sigma = _floats(self.plusplus_translation_sigma)
        self.init_z_range = _floats(self.init_z_range)
        ts, pts, zr = self.translation_sigma, self.plusplus_translation_sigma, self.init_z_range
        # every float must be finite (``_real``: ±inf / NaN / a string → NaN, which fails each check); None only
        # where it is documented (a check off, the codebook's value)
        checks = [
            (self.variant in VARIANTS,
             "variant 'single_frame' is the single-frame baseline, not a PoseRBPF filter: build it with "
             "rbpf.api.build_tracker or rbpf.api.Tracker.load (trainers.track filter=single_frame)"
             if self.variant == "single_frame" else
             f"variant must be one of {VARIANTS + ('single_frame',)}, got {_shown(self.variant)}"),
            (_count(self.num_particles) >= 1,
             f"num_particles must be >= 1 (an integer), got {_shown(self.num_particles)}"),
            (self.resample_method in tuple(_RESAMPLERS),
             f"resample_method must be one of {tuple(_RESAMPLERS)}, got {_shown(self.resample_method)}"),
            (self.match_dtype in tuple(_DTYPES),
             f"match_dtype must be one of {tuple(_DTYPES)}, got {_shown(self.match_dtype)}"),
            (0.0 <= _real(self.alpha) <= 1.0,
             "alpha must be in [0, 1] (the share of the mean translation's last velocity the motion model carries "
             f"on: 0 = none, 1 = constant velocity), got {_shown(self.alpha)}"),
            (_finite_tuple(ts, 3) and min(ts) >= 0,
             f"translation_sigma must be 3 finite stds >= 0 (m), got {_shown(ts)}"),
            (_finite_tuple(pts, 3) and min(pts) >= 0,
             f"plusplus_translation_sigma must be 3 finite stds >= 0 (m), got {_shown(pts)}"),
            (_finite_tuple(zr, 2) and 0 < zr[0] <= zr[1],
             f"init_z_range must be [z_min, z_max] with 0 < z_min <= z_max < inf (m), got {_shown(zr)}"),
            (self.init_depth in ("box", "range"),
             f"init_depth must be 'box' or 'range', got {_shown(self.init_depth)}"),
            (0 <= _real(self.init_depth_margin) < 1,
             f"init_depth_margin must be in [0, 1), got {_shown(self.init_depth_margin)}"),
            (self.lost_threshold is None or -1.0 <= _real(self.lost_threshold) <= 1.0,
             "lost_threshold must be null (the codebook's calibrated value) or a cosine in [-1, 1], "
             f"got {_shown(self.lost_threshold)}"),
            (self.box_check_iou is None or 0.0 < _real(self.box_check_iou) < 1.0,
             f"box_check_iou must be null (no check) or an IoU in (0, 1), got {_shown(self.box_check_iou)}"),
            (self.depth_check is None or 0.0 < _real(self.depth_check) < 1.0,
             f"depth_check must be null (no check) or a share of pixels in (0, 1), got {_shown(self.depth_check)}"),
            (self.redetect_every is None or _count(self.redetect_every) >= 1,
             "redetect_every must be null (no re-detection) or a number of frames with a box >= 1, "
             f"got {_shown(self.redetect_every)}"),
            (_real(self.redetect_gain) > 0,
             "redetect_gain must be > 0 and finite (a log-likelihood ratio; redetect_every=null turns re-detection "
             f"off), got {_shown(self.redetect_gain)}"),
            (_real(self.similarity_sigma) > 0 and _real(self.depth_sigma) > 0,
             "similarity_sigma and depth_sigma must be > 0 and finite, got "
             f"{_shown(self.similarity_sigma)} and {_shown(self.depth_sigma)}"),
            (_real(self.rotation_sigma_deg) >= 0,
             f"rotation_sigma_deg must be >= 0 and finite (degrees), got {_shown(self.rotation_sigma_deg)}"),
            (_real(self.blur_truncate) > 0,
             f"blur_truncate must be > 0 and finite (the blur's radius in σ), got {_shown(self.blur_truncate)}"),
            (_real(self.depth_margin) > 0 and _real(self.depth_tau) > 0,
             f"depth_margin and depth_tau must be > 0 and finite (m), got {_shown(self.depth_margin)} and "
             f"{_shown(self.depth_tau)}"),
            (_real(self.init_centre_jitter) >= 0,
             f"init_centre_jitter must be >= 0 and finite, got {_shown(self.init_centre_jitter)}"),
            (self.init_box_sigma is None or _real(self.init_box_sigma) > 0,
             "init_box_sigma must be null (codebook score alone) or a finite number > 0 (std of 1 - IoU), "
             f"got {_shown(self.init_box_sigma)}"),
            (self.box_sigma is None or _real(self.box_sigma) > 0,
             "box_sigma must be null (no box likelihood) or a finite number > 0 (std of 1 - IoU), "
             f"got {_shown(self.box_sigma)}"),
            (0.0 <= _real(self.plusplus_fraction) <= 1.0,
             f"plusplus_fraction must be in [0, 1], got {_shown(self.plusplus_fraction)}"),
            (0.0 <= _real(self.ess_threshold) <= 1.0,
             f"ess_threshold must be in [0, 1], got {_shown(self.ess_threshold)}"),
            (_count(self.init_hypotheses) >= 1 and _count(self.depth_size) >= 1,
             f"init_hypotheses and depth_size must be >= 1 (integers), got {_shown(self.init_hypotheses)} and "
             f"{_shown(self.depth_size)}"),
            (_count(self.encoder_batch) >= 1,
             f"encoder_batch must be >= 1 (an integer: RoIs encoded at once), got {_shown(self.encoder_batch)}"),
            (self.box_fill is None or 0.0 < _real(self.box_fill) <= 1.0,
             f"box_fill must be null (the codebook's view fill) or in (0, 1], got {_shown(self.box_fill)}"),
            (_real(self.neighbourhood_deg) > 0,
             f"neighbourhood_deg must be > 0 and finite (degrees), got {_shown(self.neighbourhood_deg)}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"filter config: {message}")
        usable_device(self.device, "filter.device", here=False)  # a config may be checked where it does not run

    @classmethod
    def from_dict(cls, values: dict) -> "FilterConfig":
        """Build from a plain mapping (e.g. a resolved Hydra ``filter`` node); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"filter config: unknown keys {unknown}; expected a subset of {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict:
        return asdict(self)


#: Failure threshold of a codebook without a calibrated one (built with ``codebook.evaluate=false``, or before
#: calibration was stored).
FALLBACK_LOST_THRESHOLD = 0.5


def resolve_lost_threshold(value: float | None, codebook) -> float:
    """``value`` when set, else the object-specific threshold calibrated at training time and stored in the
    codebook's meta (``lost_threshold``), else :data:`FALLBACK_LOST_THRESHOLD` with a warning."""
    if value is not None:
        return float(value)
    stored = codebook.meta.get("lost_threshold")
    if stored is None:
        import warnings

        warnings.warn(f"codebook of {codebook.meta.get('object', '?')} has no calibrated lost_threshold (built with "
                      f"codebook.evaluate=false or by an older version; run python -m trainers.codebook "
                      f"action=evaluate with the settings it was built with); using {FALLBACK_LOST_THRESHOLD}",
                      stacklevel=3)
        return FALLBACK_LOST_THRESHOLD
    return float(stored)


@contextmanager
def _single_thread():
    """Run the many small ``(M,)``-sized ops of the estimate on one thread: each parallel region costs more
    than it saves at this size, and far more when another process holds the other core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class PoseRBPF:
    """Rao-Blackwellized particle filter for the 6D pose of one object.

    Args:
        config: :class:`FilterConfig`.
        encoder: the auto-encoder (``.encode(x)``, inputs (B, 3, S, S) in [0, 1]); converted to
            channels_last in place when ``config.channels_last``.
        codebook: :class:`rbpf.codebook.Codebook` (codes, grid, canonical view).
        depth_renderer: for ``rgbd``: callable ``(R (N,3,3), t (N,3), [Intrinsics]) → depth (N, h, w)``,
            e.g. :class:`rbpf.filter.observation.MeshDepthRenderer`.
        pose_source: for ``plusplus``: a :class:`rbpf.filter.sources.PoseSource`.

    Memory: two ``(N + 1, M)`` float32 buffers, whatever the variant — the distributions and the blurred
    priors — and a workspace of ``_CHUNK_ELEMENTS`` floats (16 MB; one distribution if that is larger, and no
    more than the two buffers' rows). Within a step the distributions' buffer
    is spent: ``predict`` uses it as the blur's intermediate (its rows are blurred into the priors first), and
    ``update`` writes the similarities, the likelihoods and then the unnormalised posterior into it (the
    bfloat16 matmul and the gather of the priors go through the workspace, a slice of bins or of particles at
    a time); ``resample`` gathers the ancestors' posteriors into the priors' buffer, which then swaps with
    it. The encoder sees at most ``encoder_batch`` RoIs at once. So from ``predict`` to ``resample`` the
    distributions are not readable (``predict``, ``estimate`` and ``rotation_summary`` refuse), and a step or
    a re-initialisation that fails midway (e.g. ``rgbd`` on a frame without depth) drops the particles: the
    next box re-initialises the filter.

    Note: turns on ``torch.set_flush_denormal(True)`` (process-wide): products of tiny probabilities would
    otherwise run through the CPU's slow denormal path (several times slower blur and update).
    """

    def __init__(self, config: FilterConfig, encoder, codebook, depth_renderer=None, pose_source=None) -> None:
        self.models = observation_models(config.variant, depth_renderer, pose_source)
        self.config, self.codebook = config, codebook
        torch.set_flush_denormal(True)
        self.device = torch.device(config.device)
        self.encoder = encoder.to(self.device).eval()
        if config.channels_last:
            self.encoder = self.encoder.to(memory_format=torch.channels_last)
        # the dtypes that run: bf16 only where the device computes it natively (rbpf.precision)
        self.encoder_dtype = compute_dtype(config.bf16_encoder, self.device)
        self._fused = FusedEncoder(self.encoder, self.encoder_dtype, config.encoder_batch) \
            if config.fused_encoder and FusedEncoder.supports(self.encoder, self.device) else None
        self.depth_renderer, self.pose_source = depth_renderer, pose_source
        self.grid, self.view = codebook.grid, codebook.view
        # the view boxes on the filter's device once (the box check and the box likelihood read them every frame)
        self._box_table = None if codebook.boxes is None else codebook.boxes.to(self.device)
        # what the variant does with a frame's box, fixed by the config and the models: needs one every frame
        # (gt_box); else weighs the particles by it (box_sigma); and whether update() receives it at all
        self._box_every_frame = any(m.box_every_frame for m in self.models)
        self._box_likelihood = (config.box_sigma is not None and self._box_table is not None
                                and not self._box_every_frame)
        self._update_gets_box = any(m.wants_box for m in self.models) or self._box_likelihood
        self.lost_threshold = resolve_lost_threshold(config.lost_threshold, codebook)
        self.box_fill = resolve_box_fill(config.box_fill, codebook)
        unused = [k for k in ("box_check_iou", "init_box_sigma", "box_sigma") if getattr(config, k) is not None]
        if unused and self._box_table is None:
            import warnings

            warnings.warn(f"codebook of {codebook.meta.get('object', '?')} has no view boxes (built before they were "
                          f"stored; rebuild it): filter.{', filter.'.join(unused)} do nothing", stacklevel=2)
        self.generator = torch.Generator().manual_seed(int(config.seed))
        # the re-detection's hypotheses draw from their own stream: measuring never changes what the filter does;
        # spawned from the seed, so it is no other seed's main stream
        self._redetect_generator = torch.Generator().manual_seed(
            int(np.random.SeedSequence((int(config.seed), 1)).generate_state(1, np.uint64)[0]))
        self.blur = rotation_blur_operators(self.grid, config.rotation_sigma_deg, config.blur_truncate,
                                            device=self.device)
        self.quaternions = self.grid.quaternions(torch.float32, self.device)
        self.rotations = self.grid.matrices(torch.float32, self.device)
        self.match_dtype = compute_dtype(_DTYPES[config.match_dtype] == torch.bfloat16, self.device)
        n, m = config.num_particles, self.grid.size
        f32 = dict(dtype=torch.float32, device=self.device)
        self._distributions = torch.empty(n + 1, m, **f32)
        self._prior = torch.empty(n + 1, m, **f32)
        self._work = torch.empty(max(m, min((n + 1) * m, _CHUNK_ELEMENTS)), **f32)  # see "Memory" above
        self.state: ParticleState | None = None
        self.lost = False
        self._prior_index: Tensor | None = None
        self._prior_rows = 0
        self._mass: Tensor | None = None
        self._mid_step = False  # from predict() to resample(): the distributions' buffer is spent
        self._previous_R: Tensor | None = None
        self._estimated: Estimate | None = None  # this step's estimate (estimate() commits the mean once)
        self._boxed_frames = 0
        self._diag: dict = {}
        self._timings: dict = {}

    # -- helpers ----------------------------------------------------------------------------------------
    def _clock(self) -> float:
        """Now, after the device's queued work when ``sync_timings`` asks for it."""
        if self.config.sync_timings and self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def _tick(self, stage: str, start: float) -> float:
        now = self._clock()
        self._timings[stage] = self._timings.get(stage, 0.0) + now - start
        return now

    def _randn(self, *shape) -> Tensor:
        return torch.randn(*shape, generator=self.generator).to(self.device)

    def _codes(self, image: Tensor, translations: Tensor, K: Tensor, t0: float) -> tuple[Tensor, Tensor, float]:
        """RoIs of ``translations`` cropped and encoded, ``encoder_batch`` at a time (bounds the activations'
        memory); the crop and encode times are summed over the batches."""
        view = self.view
        boxes = roi_boxes(translations, K, view.z0, view.size, view.focal)
        t0 = self._tick("crop", t0)
        codes = []
        for part in boxes.split(self.config.encoder_batch):
            rois = crop_rois(image, part, view.size)
            t0 = self._tick("crop", t0)
            if self._fused is not None:
                codes.append(self._fused(rois))
            else:
                codes.append(encode_images(self.encoder, rois, self.device, autocast=self.config.bf16_encoder))
            del rois
            t0 = self._tick("encode", t0)
        return (codes[0] if len(codes) == 1 else torch.cat(codes)), boxes, t0

    def _similarities(self, query: Tensor, out: Tensor) -> Tensor:
        """``out ← query @ codes`` (float32) in ``match_dtype``: a bfloat16 matmul goes through the workspace,
        a slice of bins at a time (each slice is then widened into ``out``: the same values as one matmul).

        Shape: query (N, D), out (N, M) float32 → out
        """
        book = self.codebook.codes_as(self.match_dtype, self.device)
        if self.match_dtype == torch.float32:
            return torch.matmul(query, book, out=out)
        n, m = out.shape
        work = self._work.view(self.match_dtype)
        width = max(1, min(m, work.numel() // n))
        for a in range(0, m, width):
            b = min(a + width, m)
            part = work[: n * (b - a)].view(n, b - a)
            torch.matmul(query, book[:, a:b], out=part)
            out[:, a:b].copy_(part)
        return out

    # -- filter steps -----------------------------------------------------------------------------------
    def _init_depths(self, frame: Frame, box: Tensor, K: Tensor, h: int,
                     generator: torch.Generator) -> tuple[Tensor, tuple[float, float]]:
        """``h`` depths of the initial hypotheses (see ``FilterConfig.init_depth``), uniform in inverse depth
        (i.e. in image scale) over the range the box allows for any rotation; for ``rgbd`` with depth, half of
        them around the depth measured in the box instead (an occluder in front of the object makes that
        measurement wrong, so the box range always keeps the other half). Returns the depths and the box range."""
        cfg = self.config
        if cfg.init_depth == "range":
            ranges = [(cfg.init_z_range, h)]
        else:
            z_min, z_max = box_depth_range(box, K, self.codebook, self.box_fill, cfg.init_depth_margin)
            ranges = [((max(z_min, 1e-3), max(z_max, z_min + 1e-6)), h)]
            measured = next((d for d in (m.depth_prior(self, frame, box) for m in self.models) if d is not None),
                             None)
            if measured is not None and h >= 2:
                near = max(measured[0] - 0.1 * self._diameter(), 1e-3)
                far = measured[1] + 0.6 * self._diameter()
                ranges = [(ranges[0][0], h - h // 2), ((near, far), h // 2)]
        u = torch.rand(h, generator=generator).to(self.device)
        parts, start = [], 0
        for (lo, hi), count in ranges:
            v = u[start:start + count]
            parts.append(1.0 / (1.0 / hi + (1.0 / lo - 1.0 / hi) * v))
            start += count
        return torch.cat(parts), ranges[0][0]

    def _diameter(self) -> float:
        """The object's diameter in metres, from the canonical view (``z0 = focal · d / (fill · size)``)."""
        return self.view.diameter(self.box_fill)

    @torch.no_grad()
    def initialize(self, frame: Frame, box) -> Estimate:
        """Initialise from a 2D box: back-project its (jittered) centre at depths uniform in inverse depth
        (i.e. in image scale) over the range the box allows (``init_depth``), score all hypotheses in one batch
        (``P(Z | T) = Σ_R`` likelihood; × the depth likelihood for ``rgbd``, see :meth:`_init_depths`; × the
        start-box agreement with ``init_box_sigma``, see :meth:`_box_agreement_likelihood`), then re-place the
        best one with the box of its best codebook view (:func:`~rbpf.filter.sources.matched_box_translation`)
        and keep whichever of the two scores higher; its translation and rotation likelihood start all particles.
        Returns the estimate of this frame.

        Shape: box (4,) ``(x0, y0, x1, y1)`` pixels
        """
        box = self._box(box, frame)
        if frame.depth is None and any(m.needs_depth for m in self.models):  # not only from the second frame on
            raise ValueError(f"filter variant {self.config.variant!r} needs frames with depth (Frame.depth), "
                             f"image {frame.im_id} has none")
        with self._spending_state():  # the hypotheses' scores go into the state's buffers
            return self._initialize(frame, box)

    def _hypotheses(self, frame: Frame, box: Tensor, K: Tensor,
                    generator: torch.Generator) -> tuple[Tensor, tuple[float, float]]:
        """The ``init_hypotheses`` translations a box stands for: its centre jittered by ``init_centre_jitter``
        of its size, back-projected at the depths of :meth:`_init_depths`, drawn from ``generator``. Returns them
        and the box's depth range.

        Shape: box (4,), K (3, 3) → (H, 3)
        """
        cfg = self.config
        centre, size = box_centre_and_size(box)
        h = cfg.init_hypotheses
        z, z_range = self._init_depths(frame, box, K, h, generator)
        jitter = torch.randn(h, 2, generator=generator).to(self.device)
        centres = centre + jitter * cfg.init_centre_jitter * size
        return backproject(centres, z, K), z_range

    def _initialize(self, frame: Frame, box: Tensor) -> Estimate:
        cfg = self.config
        self._timings = {}
        t0 = time.perf_counter()
        K = frame.intrinsics.tensor(torch.float32, self.device)
        hypotheses, (z_min, z_max) = self._hypotheses(frame, box, K, self.generator)
        h = len(hypotheses)
        image = image_tensor(frame.image, self.device)
        codes, boxes, t0 = self._codes(image, hypotheses, K, t0)
        # the similarities in the priors' buffer, their likelihoods in the distributions' (a previous state is
        # spent from here on: see initialize(); more hypotheses than rows: new tensors)
        fits = h <= self._prior.shape[0]
        sims = self.codebook.similarity(codes, out=self._prior[:h] if fits else None)
        t0 = self._tick("match", t0)
        best_bins = sims.argmax(dim=1)
        lik, _, _, top = rotation_likelihood(sims, cfg.similarity_sigma,  # keeps the raw sims for below
                                             out=self._distributions[:h] if fits else None)
        scores = self._hypothesis_scores(lik, hypotheses, box, K)
        t0 = self._tick("likelihood", t0)
        scores = scores * self._model_scores(frame, boxes, best_bins, K, t0, hypotheses)  # times its own stages
        t0 = self._clock()
        best = int(scores.argmax())
        dist = self._distributions  # the state's buffer (it rotates with resampling)
        if self._box_table is None:  # no view boxes: the diameter rule is no better than the hypotheses
            dist[0] = lik[best] / lik[best].sum()  # (row ``best`` is read before row 0 is written)
            self._start(hypotheses[best])
            self._tick("likelihood", t0)
            return self._started(top, z_min, z_max)
        # the best hypothesis re-placed with the box of its best view (that view's scale and centre offset)
        refined = matched_box_translation(box, K, self.codebook, best_bins[best], self.box_fill)
        codes_r, boxes_r, t0 = self._codes(image, refined[None], K, t0)
        both = torch.cat((sims[best:best + 1], self.codebook.similarity(codes_r)))
        lik2, _, bins2, top2 = rotation_likelihood(both, cfg.similarity_sigma)  # one φ centre for the pair
        pair_t = torch.stack((hypotheses[best], refined))
        pair = self._hypothesis_scores(lik2, pair_t, box, K)
        t0 = self._tick("likelihood", t0)
        pair = pair * self._model_scores(frame, torch.cat((boxes[best:best + 1], boxes_r)), bins2, K, t0, pair_t)
        t0 = self._clock()
        pick = int(pair.argmax())
        dist[0] = lik2[pick] / lik2[pick].sum()  # lik2 is a new tensor
        self._start((hypotheses[best], refined)[pick])
        self._tick("likelihood", t0)
        return self._started(torch.maximum(top, top2), z_min, z_max)

    def _box_agreement_likelihood(self, t: Tensor, likelihood: Tensor, box: Tensor, K: Tensor,
                                  sigma: float | None = None) -> Tensor:
        """How well each translation ``t`` agrees with a detector ``box`` under its own rotation weights
        ``P(R | ·)`` (a row of ``likelihood``): ``Σ_R P(R | ·) φ_box(IoU(box_R(t), box)) / Σ_R P(R | ·)`` over its
        :data:`BOX_BINS` most likely (allocentric) bins, ``box_R(t)`` the view box of ``R`` at ``t``
        (:func:`~rbpf.filter.observation.box_likelihood`); ones without ``sigma`` or view boxes. The codebook
        score alone hardly tells depths apart when a crop at a wrong scale matches another view almost as well
        (a small encoder, a box-like object); the box does. Every likely rotation's box is weighed, so the depth
        does not rest on the best match alone.

        Two callers: (re-)initialisation scores its hypotheses under their rotation likelihoods with
        ``sigma = init_box_sigma`` (the default); :meth:`update` weighs the particles under their rotation
        posteriors with ``box_sigma``, the box likelihood ``P(Z_box | t)``.

        Shape: t (H, 3), likelihood (H, M) → (H,) float64
        """
        sigma = self.config.init_box_sigma if sigma is None else sigma
        if sigma is None or self._box_table is None:
            return torch.ones(len(t), dtype=torch.float64, device=self.device)
        weight, bins = likelihood.topk(min(BOX_BINS, likelihood.shape[1]), dim=1)
        projected = self._view_boxes(t[:, None, :], bins, K)
        agree = box_likelihood(box_ious(projected, box.expand_as(projected)), sigma)
        weight = weight.double()
        return (weight * agree.double()).sum(dim=1) / weight.sum(dim=1)

    def _hypothesis_scores(self, lik: Tensor, t: Tensor, box: Tensor, K: Tensor) -> Tensor:
        """How (re-)initialisation scores translations ``t`` against a start ``box`` from the image alone:
        ``P(Z | T) = Σ_R`` of their rotation likelihoods ``lik`` (one φ centre) × the start-box agreement
        (:meth:`_box_agreement_likelihood` with ``init_box_sigma``). Initialisation multiplies in
        :meth:`_model_scores`; the re-detection does not (see :meth:`redetection_gain`).

        Shape: lik (H, M), t (H, 3) → (H,) float64
        """
        return translation_likelihood(lik).double() * self._box_agreement_likelihood(t, lik, box, K)

    def _model_scores(self, frame: Frame, rois: Tensor, bins: Tensor, K: Tensor, t0: float, t: Tensor) -> Tensor:
        """The observation models' likelihoods of hypotheses ``t`` at initialisation (``rgbd``: the depth, from
        their RoIs ``rois`` and best bins ``bins``), multiplied; ones when no model adds one.

        Shape: rois (H, 4), bins (H,), t (H, 3) → (H,) float64
        """
        scores = torch.ones(len(t), dtype=torch.float64, device=self.device)
        for m in self.models:
            extra = m.likelihood(self, frame, rois, bins, K, t0, t, initializing=True)
            if extra is not None:
                scores = scores * extra.double()
            t0 = self._clock()  # each model times its own stages from here
        return scores

    def _start(self, t: Tensor) -> None:
        """All particles at ``t`` sharing distribution row 0 (already written), equal weights."""
        n = self.config.num_particles
        dist = self._distributions
        self._mid_step, self._mass, self._prior_index, self._estimated = False, None, None, None
        self._boxed_frames = 0  # frames with a detector box since this start (re-detection counts them)
        self.state = ParticleState(t.expand(n, 3).clone(), torch.full((n,), 1.0 / n, device=self.device),
                                   dist, torch.zeros(n, dtype=torch.long, device=self.device), 1, t.clone(), t.clone())

    def _started(self, top: Tensor, z_min: float, z_max: float) -> Estimate:
        self.lost = bool(top < self.lost_threshold)
        self._previous_R = None
        self._diag = {"ess": float(self.config.num_particles), "max_similarity": float(top), "initialized": True,
                      "init_depth_range": (float(z_min), float(z_max))}
        return self.estimate()

    @torch.no_grad()
    def predict(self) -> None:
        """Motion priors: constant-velocity translations; each distinct rotation distribution blurred once."""
        st = self._require(readable=True)
        cfg = self.config
        self._timings = {}
        t0 = time.perf_counter()
        u = st.num_unique
        # the distributions are read before the blur writes its intermediate over them: they are spent
        self._mid_step, self._estimated = True, None
        with self._spending_state():
            rotation_prior_blur(st.unique, self.blur, out=self._prior[:u], workspace=st.distributions.view(-1))
        self._prior_index, self._prior_rows = st.index.clone(), u
        t0 = self._tick("blur", t0)
        sigma = torch.tensor(cfg.translation_sigma, device=self.device)
        st.translations = constant_velocity_prior(st.translations, st.mean, st.prev_mean, cfg.alpha, sigma,
                                                  self.generator)
        self._tick("motion", t0)

    @torch.no_grad()
    def update(self, frame: Frame, box=None) -> None:
        """Observation update: crop all RoIs, encode them (``encoder_batch`` at a time), match the codebook,
        rotation likelihood × blurred prior per bin, weights from the posterior sums (× depth likelihood for
        ``rgbd``). A failure here drops the particles (predict() spent their distributions).

        Args:
            frame: the current frame.
            box: 2D box of the target (required by ``gt_box``; used by the pose source of ``plusplus``).
        """
        st = self._require()
        if self._prior_index is None:
            raise RuntimeError("PoseRBPF.update() needs predict() first")
        with self._spending_state():
            self._update(st, frame, box)

    def _update(self, st: ParticleState, frame: Frame, box) -> None:
        cfg = self.config
        t0 = time.perf_counter()
        K = frame.intrinsics.tensor(torch.float32, self.device)
        for m in self.models:  # gt_box: translations from the box; plusplus: particles around a pose
            m.propose(self, frame, box if m.wants_box else None, K)
        t0 = self._tick("motion", t0)
        image = image_tensor(frame.image, self.device)
        n = st.num_particles
        shared = any(m.shared_translation for m in self.models)  # gt_box: one RoI stands for all particles
        codes, boxes, t0 = self._codes(image, st.translations[:1] if shared else st.translations, K, t0)
        # standardised similarities z = s / (σ√2) straight from the matmul (the scale rides on the N queries)
        k = 1.0 / (cfg.similarity_sigma * math.sqrt(2.0))
        query = torch.nn.functional.normalize(codes.float(), dim=-1).mul_(k).to(self.match_dtype)
        lik = st.distributions[:n]  # spent: similarities, likelihoods, then the posterior
        self._similarities(query, out=lik[: len(query)])
        if shared:
            lik[1:] = lik[0]
            boxes = boxes.expand(n, 4)
        t0 = self._tick("match", t0)
        top_z = lik.amax(dim=1).max()
        top = top_z / k
        best_bin = lik.argmax(dim=1) if any(m.needs_best_bins for m in self.models) else None
        gaussian_likelihood_(lik, top_z)
        rows = self._prior_rows
        _, mass = rotation_posterior(lik, self._prior[:rows], self._prior_index, lik, workspace=self._work)
        log_w = torch.log(mass.double())
        t0 = self._tick("likelihood", t0)
        for m in self.models:  # rgbd: × the depth likelihood
            extra = m.likelihood(self, frame, boxes, best_bin, K, t0)
            if extra is not None:
                log_w = log_w + torch.log(extra.double())
            t0 = self._clock()  # the model timed its own stages; the next stage starts now
        if box is not None and self._box_likelihood:  # × the box likelihood under each rotation posterior
            log_w = log_w + torch.log(self._box_agreement_likelihood(st.translations, lik, self._box(box, frame), K,
                                                                     cfg.box_sigma))
            t0 = self._tick("box_likelihood", t0)
        if not cfg.resample_every_frame:
            log_w = log_w + torch.log(st.weights.double())
        st.weights = torch.softmax(log_w, 0).float()
        self._mass = mass
        self._prior_index = None
        self.lost = bool(top < self.lost_threshold)
        self._diag = {"ess": float(effective_sample_size(st.weights)), "max_similarity": float(top),
                      "initialized": False}
        if cfg.depth_check is not None:  # rgbd: how far the measured depth says the object is not there
            for m in self.models:
                share = m.contradiction(st.weights)
                if share is not None:
                    self._diag["depth_violation"] = share

    @torch.no_grad()
    def resample(self) -> bool:
        """Systematic (or stratified) resampling when ``resample_every_frame`` or ESS < threshold · N; the
        distinct ancestors' posteriors become the (normalised) distributions. Returns whether it resampled."""
        st = self._require()
        if self._mass is None:
            raise RuntimeError("PoseRBPF.resample() needs update() first")
        with self._spending_state():  # the posterior is gathered into the priors' buffer
            return self._resample(st)

    def _resample(self, st: ParticleState) -> bool:
        cfg = self.config
        t0 = time.perf_counter()
        n = st.num_particles
        post, mass = st.distributions, self._mass  # update() left the unnormalised posterior there
        do = cfg.resample_every_frame or float(effective_sample_size(st.weights)) < cfg.ess_threshold * n
        if do:
            idx = _RESAMPLERS[cfg.resample_method](st.weights, self.generator).to(self.device)
            unique, inverse = torch.unique(idx, return_inverse=True)
            u = unique.numel()
            rows = self._prior[:u]  # free again: the ancestors' posteriors go there, and it takes over
            torch.gather(post, 0, unique[:, None].expand(rows.shape), out=rows).div_(mass[unique, None])
            self._distributions, self._prior = self._prior, self._distributions
            st.distributions = self._distributions
            st.translations = st.translations[idx]
            st.weights = torch.full((n,), 1.0 / n, device=self.device)
            st.index, st.num_unique = inverse, u
        else:
            post[:n].div_(mass[:, None])
            st.index, st.num_unique = torch.arange(n, device=self.device), n
        self._mass = None
        self._mid_step = False
        self._tick("resample", t0)
        return do

    @torch.no_grad()
    def estimate(self) -> Estimate:
        """Mean translation; rotation: summary (max per bin over the distributions) → bins within
        ``neighbourhood_deg`` of the previous estimate (of the argmax on the first frame) → Markley average,
        converted to egocentric with the mean translation's ray. Returns the pose with diagnostics."""
        st = self._require(readable=True)
        if self._estimated is not None:  # once per step: a second call returns the same pose, moves nothing
            return self._estimated
        t0 = time.perf_counter()
        t = mean_translation(st.translations, st.weights)
        summary = self._summary(st)
        with _single_thread():
            R = rotation_estimate(summary, self.quaternions, t, self._previous_R,
                                  math.radians(self.config.neighbourhood_deg))
            entropy = float(summary_entropy(summary))
        st.prev_mean, st.mean = st.mean, t
        self._previous_R = R
        self._tick("estimate", t0)
        diag = dict(self._diag, entropy=entropy, lost=self.lost, unique=st.num_unique, timings=dict(self._timings))
        self._estimated = Estimate(R, t, self.lost, diag)
        return self._estimated

    @staticmethod
    def _summary(st: ParticleState) -> Tensor:
        """:func:`rotation_summary` of the state: weighted by the rows' particles unless all weigh the same
        (after resampling, exactly 1 / N)."""
        w = st.weights
        if bool((w == w[0]).all()):
            return rotation_summary(st.unique)
        rows = torch.zeros(st.num_unique, dtype=w.dtype, device=w.device)
        rows.scatter_reduce_(0, st.index, w * len(w), "amax", include_self=False)
        return rotation_summary(st.unique, rows)

    @torch.no_grad()
    def step(self, frame: Frame, box=None) -> Estimate | None:
        """One frame of :class:`rbpf.tracking.Tracker`: (re-)initialise from ``box`` when not yet tracking or
        lost, else predict → update → resample → estimate (``box`` reaches the update only for the variants
        that use it: ``gt_box`` every frame, ``plusplus``'s pose source). Returns None when there is nothing to
        report: no box to start from, or ``gt_box`` without a box."""
        if self.state is None or (self.lost and box is not None):
            return None if box is None else self.initialize(frame, box)
        if box is None and self._box_every_frame:
            return None
        self.predict()
        self.update(frame, box if self._update_gets_box else None)
        self.resample()
        est = self.estimate()
        if box is not None and not self._box_every_frame:
            self._check_against_box(est, frame, box)
        return est

    def _check_against_box(self, est: Estimate, frame: Frame, box) -> None:
        """The failure checks a detector box allows, in order until one fails: the box check
        (``box_check_iou``), the depth check (``depth_check``, its share measured by the update) and the
        re-detection (``redetect_every``). A failed one flags ``est`` lost: the next box re-starts the filter.
        Each writes its measure into the diagnostics (``box_iou``, ``depth_violation``, ``redetect_gain``)."""
        cfg, d = self.config, est.diagnostics
        self._boxed_frames += 1
        failed = est.lost
        if not failed and cfg.box_check_iou is not None:  # the estimate's box and the detector's disagree
            d["box_iou"] = self.box_agreement(est, frame, box)
            failed = d["box_iou"] < cfg.box_check_iou
        if not failed and d.get("depth_violation") is not None:  # the measured depth says it is not there
            failed = d["depth_violation"] > cfg.depth_check
        if not failed and cfg.redetect_every is not None and self._boxed_frames % cfg.redetect_every == 0:
            t0 = time.perf_counter()
            d["redetect_gain"] = self.redetection_gain(est, frame, box)  # the box holds a better hypothesis
            d["timings"]["redetect"] = time.perf_counter() - t0
            failed = d["redetect_gain"] > cfg.redetect_gain
        if failed:
            self.lost = est.lost = d["lost"] = True

    @torch.no_grad()
    def redetection_gain(self, est: Estimate, frame: Frame, box) -> float:
        """How much better than the estimate a fresh start from ``box`` would explain the frame: the box's
        initial hypotheses (:meth:`_hypotheses`, from a generator of their own) and the estimate's translation
        scored together on the image and the box (``Σ_R`` codebook likelihood with one φ centre × the start-box
        agreement with ``init_box_sigma``), and ``log(max_h score_h / score_est)``. Rotation-free on purpose:
        the particles' rotation distributions carry the history that may hold them at a wrong rotation and depth
        whose box fits. Not the depth likelihood, even for ``rgbd``: its φ′ is centred at the best hypothesis
        and sharp, so a fresh hypothesis a little better aligned with the surface than the particles' mean
        would beat a well-tracked estimate (README, "Filter variants"). Writes only scratch buffers (the state
        stays as it was).
        """
        cfg = self.config
        K = frame.intrinsics.tensor(torch.float32, self.device)
        box = self._box(box, frame)
        hypotheses, _ = self._hypotheses(frame, box, K, self._redetect_generator)
        t = torch.cat((hypotheses, est.t.to(device=self.device, dtype=torch.float32)[None]))
        codes = self._codes(image_tensor(frame.image, self.device), t, K, time.perf_counter())[0]
        # between steps the priors' buffer is free (predict() writes it anew): similarities, then likelihoods
        sims = self.codebook.similarity(codes, out=self._prior[: len(t)] if len(t) <= self._prior.shape[0] else None)
        lik = rotation_likelihood(sims, cfg.similarity_sigma, out=sims)[0]
        scores = self._hypothesis_scores(lik, t, box, K)
        return float(torch.log(scores[:-1].max() / scores[-1]))

    def box_agreement(self, est: Estimate, frame: Frame, box) -> float:
        """IoU of a detector ``box`` with the box ``est`` projects to: the codebook view box of the estimate's
        allocentric bin at its translation (:func:`rbpf.camera.box_from_translation`); 1.0 for a codebook
        without view boxes (nothing to compare)."""
        if self._box_table is None:
            return 1.0
        K = frame.intrinsics.tensor(torch.float32, self.device)
        t = est.t.to(device=self.device, dtype=torch.float32)
        R_allo = egocentric_to_allocentric(est.R.to(device=self.device, dtype=torch.float32)[None], t[None])
        return box_iou(self._view_boxes(t, self.grid.nearest(R_allo)[0][0], K), self._box(box, frame))

    def _view_boxes(self, t: Tensor, bins: Tensor, K: Tensor) -> Tensor:
        """The tight boxes the codebook views ``bins`` (allocentric) project to at translations ``t``
        (:func:`rbpf.camera.box_from_translation` of their stored view boxes).

        Shape: t (..., 3) broadcast with bins (...) → (..., 4)
        """
        view = self.view
        return box_from_translation(t, K, self._box_table[bins], view.z0, view.focal,
                                    (view.size - 1) / 2)

    #: :class:`rbpf.tracking.Tracker`: an ``initialized`` estimate (re-)starts the filter's state.
    temporal = True

    def rotation_summary(self) -> Tensor | None:
        """Max over the particles' rotation distributions, per bin (None before the first box)."""
        return None if self.state is None else self._summary(self._require(readable=True))

    def particle_boxes(self, frame: Frame, box=None):
        """The particles' RoIs in ``frame`` (continuous pixels), or None before the first box.

        Shape: → (N, 4) numpy
        """
        if self.state is None:
            return None
        K = frame.intrinsics.tensor(torch.float32, self.device)
        return roi_boxes(self.state.translations, K, self.view.z0, self.view.size, self.view.focal).cpu().numpy()

    @contextmanager
    def _spending_state(self):
        """Around work that overwrites the state's buffers: if it fails midway, the particles are dropped (the
        next box re-initialises the filter), so no half-written rows are ever read as distributions."""
        try:
            yield
        except BaseException:
            self._drop_state()
            raise

    def _drop_state(self) -> None:
        """Forget the particles (a step that failed midway spent the distributions' buffer): the filter is
        as before its first box, and the next box re-initialises it."""
        self.state, self._mid_step, self._mass, self._prior_index, self.lost = None, False, None, None, True
        self._estimated = None

    def _require(self, readable: bool = False) -> ParticleState:
        """The state; ``readable``: its distributions too (not from ``predict`` to ``resample``)."""
        if self.state is None:
            raise RuntimeError("PoseRBPF is not initialised: call initialize(frame, box) or step(frame, box)")
        if readable and self._mid_step:
            raise RuntimeError("PoseRBPF.predict() spent the distributions' buffer (update() puts the posterior "
                               "there): call update() and resample() before predict(), estimate() or "
                               "rotation_summary()")
        return self.state

    def _box(self, box, frame: Frame) -> Tensor:
        K = frame.intrinsics
        return torch.as_tensor(check_box(box, K.width, K.height), dtype=torch.float32, device=self.device)
