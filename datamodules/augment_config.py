"""The domain-randomisation settings of the auto-encoder's training pairs (:class:`AugmentConfig`), apart from
:mod:`datamodules.ae_stream`, which renders and composes them: a plain dataclass with no heavy import, so that the
Hydra schema made from it (:mod:`trainers.schemas`, registered whenever ``trainers`` is imported) does not load
Lightning (and the torchmetrics and SciPy signal modules it brings) into every entry point: ``trainers.evaluate``
and ``trainers.compare`` never need it, ``trainers.track`` only for its logger."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AugmentConfig"]


@dataclass
class AugmentConfig:
    """Domain-randomisation settings (what they act on: :mod:`datamodules.ae_stream`).

    Args:
        shift_px: max crop shift in pixels at 128² (scaled with the image size).
        reshift: draw each sample's shift anew every time it is composed (the rendered view translated by whole
            pixels; a pooled view then appears at a new offset in every batch, not at the one it was rendered
            with). The rendered shift and a whole-pixel translation are the same image for a pinhole camera.
        scale_range: crop zoom range.
        n_distractors: occluder sprites pasted per sample.
        n_clutter: with probability ``clutter_prob``, up to this many more sprites pasted *behind* the object
            (other objects in the background).
        retexture_prob: share of rendered sprites whose colours are replaced by a procedural background
            pattern, keeping their shading (random textures and colours on the distractors beyond their own).
        distractor_pool: distinct occluder meshes per worker (reused; a new mesh costs an upload).
        distractor_depth: occluder depth range as fractions of z0 (in front of the object).
        distractor_spread: sprite centres uniform within ± this fraction of the half image.
        sprite_pool: rendered sprites kept per worker (None → fresh sprites for every occluder).
        sprite_refresh: sprites re-rendered per batch when pooled.
        n_lights: random lights per sample (1..n_lights).
        ambient_range: ambient light range.
        background_prob: share of samples with a photo background (the rest black).
        brightness, contrast, saturation, hue: colour jitter strengths (relative; hue in turns).
        jitter_prob: probability of colour jitter per image.
        noise_std, noise_prob: Gaussian noise.
        blur_prob, blur_sigma: Gaussian blur (5×5 kernel).
    """

    shift_px: float = 5.0
    reshift: bool = False
    scale_range: tuple = (0.975, 1.025)
    n_distractors: int = 3
    n_clutter: int = 0
    clutter_prob: float = 0.5
    retexture_prob: float = 0.0
    distractor_pool: int = 24
    distractor_depth: tuple = (0.7, 0.95)
    distractor_spread: float = 1.5
    sprite_pool: int | None = None
    sprite_refresh: int = 8
    n_lights: int = 2
    ambient_range: tuple = (0.1, 0.5)
    background_prob: float = 1.0
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    jitter_prob: float = 0.8
    noise_std: float = 0.03
    noise_prob: float = 0.5
    blur_prob: float = 0.3
    blur_sigma: tuple = (0.1, 1.2)

    @property
    def sprites_per_sample(self) -> int:
        """Sprites :func:`datamodules.ae_stream.compose` consumes per sample (occluders in front, clutter behind)."""
        return int(self.n_distractors) + int(self.n_clutter)

    def __post_init__(self) -> None:
        for name in ("clutter_prob", "retexture_prob", "background_prob", "jitter_prob", "noise_prob", "blur_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"augment.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.n_distractors < 0 or self.n_clutter < 0:
            raise ValueError(f"augment.n_distractors and augment.n_clutter must be >= 0, "
                             f"got {self.n_distractors} and {self.n_clutter}")
        if self.sprite_pool is not None and not 1 <= self.sprite_refresh <= self.sprite_pool:
            raise ValueError(f"augment.sprite_refresh must be in [1, sprite_pool={self.sprite_pool}], "
                             f"got {self.sprite_refresh}")
