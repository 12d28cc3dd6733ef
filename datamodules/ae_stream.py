"""Domain-randomised training pairs for the Augmented Auto-Encoder: rendered object views composed with
background photos, occluder sprites and colour augmentation, as an endless ``IterableDataset``
(:class:`AEPairStream`). Lightning stays out of this module (:mod:`datamodules.render_ae` holds the Lightning
DataModule over it): a ``spawn`` DataLoader worker imports the stream's module and its parent's main module, so
it starts without Lightning under a main that does not load it at import: a test, a benchmark, the demo, and
``python -m trainers.train``, which loads Lightning only inside the fit.

What is rendered (one GL context per process): for each sample a rotation uniform on SO(3) with the object
origin at T0 = (0, 0, z0) of the canonical view, twice — the *input view* with random lights at jittered
intrinsics (the crop shifted by up to ±``shift_px`` pixels at 128², scaled proportionally at other sizes,
and zoomed by ``scale_range``) as RGB + mask, and the *target* in the canonical view (canonical lights,
black background, centred). Occluder *sprites*: procedural distractor meshes at random rotations and depths
in front of the object, rendered centred as RGB + mask.

What is composed per batch (torch, every batch anew): a random background-photo crop under the object mask,
``n_distractors`` sprites pasted in front at random offsets, then colour jitter, blur and Gaussian noise on
the whole batch (:func:`batch_augment`).

Pools (optional): with ``pool_size`` the stream keeps that many rendered samples and re-renders
``pool_refresh`` of them (the oldest) per batch, drawing each batch from the pool; ``augment.sprite_pool``
does the same for sprites (``sprite_refresh`` per batch). ``None`` renders everything for every sample (the
paper's recipe). Composition is always redone, so every batch is a new set of inputs.

Convention:
    Images are float32 ``(B, 3, S, S)`` in [0, 1]; uint8 arrays ``(N, S, S, 3)`` before composition. Every
    worker of every rank draws from its own ``numpy.random.SeedSequence([seed, rank, worker_id])``, so
    streams are deterministic and distinct.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from functools import lru_cache
from dataclasses import dataclass, fields

import kornia.augmentation as K
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import IterableDataset, get_worker_info

from datamodules.augment_config import AugmentConfig
from datamodules.backgrounds import BackgroundSource
from rbpf.camera import Intrinsics
from rbpf.codebook import CanonicalView, to_tensor_images
from rbpf.rotations import quaternion_to_matrix

__all__ = ["AugmentConfig", "SampleParams", "RenderedViews", "Sprites", "RingPool", "ComposedBatch",
           "PairRenderer", "compose", "batch_augment", "background_batch", "fresh_batch", "AEPairStream",
           "benchmark_stream"]


@dataclass
class SampleParams:
    """The random parameters of one rendered input view.

    Shape: rotation (3, 3)
    """

    rotation: np.ndarray
    input_intrinsics: Intrinsics
    shift: tuple
    scale: float
    lights: list
    ambient: float


@dataclass
class RenderedViews:
    """Rendered object views before composition (a pool's content).

    Shape: rotation (N, 3, 3) float64; shift (N, 2) px; scale (N,); image (N, S, S, 3) uint8 (input view,
    black where empty); mask (N, S, S) bool (object pixels of the input view); target (N, S, S, 3) uint8
    """

    rotation: np.ndarray
    shift: np.ndarray
    scale: np.ndarray
    image: np.ndarray
    mask: np.ndarray
    target: np.ndarray

    def __len__(self) -> int:
        return len(self.rotation)


@dataclass
class Sprites:
    """Rendered occluders, centred. Shape: image (N, S, S, 3) uint8; mask (N, S, S) bool"""

    image: np.ndarray
    mask: np.ndarray

    def __len__(self) -> int:
        return len(self.image)


def _take(items, idx):
    return type(items)(**{f.name: getattr(items, f.name)[idx] for f in fields(items)})


class RingPool:
    """A fixed-size pool of rendered items refreshed oldest-first.

    Args:
        items: the initial content (:class:`RenderedViews` or :class:`Sprites`); its length is the pool size.
    """

    def __init__(self, items) -> None:
        self.items, self.next = items, 0

    def __len__(self) -> int:
        return len(self.items)

    def refresh(self, new) -> None:
        """Overwrite the ``len(new)`` oldest entries with ``new``."""
        slots = (self.next + np.arange(len(new))) % len(self)
        for f in fields(self.items):
            getattr(self.items, f.name)[slots] = getattr(new, f.name)
        self.next = int((self.next + len(new)) % len(self))

    def draw(self, rng: np.random.Generator, n: int, replace: bool = False):
        """``n`` entries drawn uniformly (without replacement unless ``replace``)."""
        return _take(self.items, rng.choice(len(self), n, replace=replace))


@dataclass
class ComposedBatch:
    """One training batch and what it was made of.

    Shape: input, composite, target, background (B, 3, S, S) float32 in [0, 1] (``composite`` is ``input``
    before colour augmentation); rotation (B, 3, 3) float64; object_mask, occluder_mask (B, S, S) bool
    (object pixels of the input view, pixels of pasted sprites); shift (B, 2) px; scale (B,)
    """

    input: Tensor
    composite: Tensor
    target: Tensor
    background: Tensor
    rotation: Tensor
    object_mask: Tensor
    occluder_mask: Tensor
    shift: Tensor
    scale: Tensor


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = torch.from_numpy(rng.normal(size=4))
    return quaternion_to_matrix(q).numpy()


class PairRenderer:
    """Renders object views and occluder sprites; owns a lazily created :class:`rbpf.render.Renderer` (one
    per process).

    Args:
        obj: target :class:`rbpf.objects.ObjectModel`.
        view: canonical view.
        augment: :class:`AugmentConfig`.
        backgrounds: background source (None → no photos).
        rng: generator for the distractor meshes.
    """

    def __init__(self, obj, view: CanonicalView, augment: AugmentConfig, backgrounds: BackgroundSource | None,
                 rng: np.random.Generator) -> None:
        from rbpf.objects import distractor_objects

        self.obj, self.view, self.aug, self.backgrounds = obj, view, augment, backgrounds
        self.distractors = distractor_objects(rng, augment.distractor_pool) if augment.sprites_per_sample else []
        self._renderer = None

    @property
    def renderer(self):
        if self._renderer is None:
            from rbpf.render import Renderer

            self._renderer = Renderer(self.view.size, self.view.size)
        return self._renderer

    def sample_params(self, rng: np.random.Generator) -> SampleParams:
        """Draw one input view's random parameters."""
        from rbpf.render import random_lights

        a, v, S = self.aug, self.view, self.view.size
        shift_max = a.shift_px * S / 128.0
        dx, dy = rng.uniform(-shift_max, shift_max, 2)
        scale = float(rng.uniform(*a.scale_range))
        c, half = (S - 1) / 2, S / (2.0 * scale)  # image centre; the full image is the box [-0.5, S - 0.5]
        box = (c + dx - half, c + dy - half, c + dx + half, c + dy + half)
        return SampleParams(rotation=_random_rotation(rng), input_intrinsics=v.intrinsics.crop(box, S),
                            shift=(float(dx), float(dy)), scale=scale,
                            lights=random_lights(rng, int(rng.integers(1, a.n_lights + 1))),
                            ambient=float(rng.uniform(*a.ambient_range)))

    def target_pose(self, params: SampleParams) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = params.rotation, self.view.t0
        return T

    def render_views(self, rng: np.random.Generator, n: int) -> RenderedViews:
        """``n`` new samples: input view (random lights, jittered intrinsics) and canonical target each."""
        S = self.view.size
        out = RenderedViews(np.zeros((n, 3, 3)), np.zeros((n, 2)), np.zeros(n), np.zeros((n, S, S, 3), np.uint8),
                            np.zeros((n, S, S), bool), np.zeros((n, S, S, 3), np.uint8))
        for i in range(n):
            p = self.sample_params(rng)
            T = self.target_pose(p)
            inp = self.renderer.render([(self.obj, T)], p.input_intrinsics, lights=p.lights, ambient=p.ambient)
            out.image[i], out.mask[i] = inp.color, inp.depth > 0
            out.target[i] = self.renderer.render([(self.obj, T)], self.view.intrinsics).color
            out.rotation[i], out.shift[i], out.scale[i] = p.rotation, p.shift, p.scale
        return out

    def render_sprites(self, rng: np.random.Generator, n: int) -> Sprites:
        """``n`` occluders (random mesh, rotation, lights, depth in ``distractor_depth`` · z0), centred."""
        from rbpf.render import random_lights

        a, v, S = self.aug, self.view, self.view.size
        out = Sprites(np.zeros((n, S, S, 3), np.uint8), np.zeros((n, S, S), bool))
        for i in range(n):
            T = np.eye(4)
            T[:3, :3], T[2, 3] = _random_rotation(rng), v.z0 * rng.uniform(*a.distractor_depth)
            mesh = self.distractors[int(rng.integers(len(self.distractors)))]
            r = self.renderer.render([(mesh, T)], v.intrinsics, lights=random_lights(rng, int(rng.integers(1, a.n_lights + 1))),
                                     ambient=float(rng.uniform(*a.ambient_range)))
            out.image[i], out.mask[i] = r.color, r.depth > 0
        _retexture(out.image, out.mask, self.pattern_families, rng, a.retexture_prob)
        return out

    @property
    def pattern_families(self) -> tuple:
        """Procedural families for re-texturing sprites: the training backgrounds' (all when none are set)."""
        from datamodules.backgrounds import FAMILIES

        fams = getattr(self.backgrounds, "families", ())
        return tuple(fams) if fams else tuple(FAMILIES)


def _overlap(S: int, dx: int, dy: int):
    """``(dst, src)`` row / column slices of an S × S image moved by whole pixels ``(dx, dy)``, clipped; None
    when nothing of it stays in the frame."""
    if abs(dx) >= S or abs(dy) >= S:
        return None
    return ((slice(max(dy, 0), S + min(dy, 0)), slice(max(dx, 0), S + min(dx, 0))),
            (slice(max(-dy, 0), S - max(dy, 0)), slice(max(-dx, 0), S - max(dx, 0))))


def _paste(canvas: Tensor, cover: Tensor, image: Tensor, mask: Tensor, dx: int, dy: int) -> None:
    """Paste ``image`` where ``mask`` (shifted by integer ``dx, dy`` pixels, clipped) over ``canvas``; mark
    ``cover``. Shape: canvas, image (3, S, S); cover, mask (S, S)"""
    overlap = _overlap(canvas.shape[-1], dx, dy)
    if overlap is None:
        return
    dst, src = overlap
    m = mask[src]
    canvas[(slice(None), *dst)] = torch.where(m, image[(slice(None), *src)], canvas[(slice(None), *dst)])
    cover[dst] |= m


def _translate(images: Tensor, masks: Tensor, offsets: np.ndarray) -> tuple[Tensor, Tensor]:
    """Each image and mask translated by its whole-pixel offset ``(dx, dy)``, zero-filled.

    Shape: images (B, 3, S, S); masks (B, S, S); offsets (B, 2) int → same shapes
    """
    out_i, out_m = torch.zeros_like(images), torch.zeros_like(masks)
    for b, (dx, dy) in enumerate(offsets.tolist()):
        overlap = _overlap(images.shape[-1], dx, dy)
        if overlap is None:
            continue
        dst, src = overlap
        out_i[(b, slice(None), *dst)] = images[(b, slice(None), *src)]
        out_m[(b, *dst)] = masks[(b, *src)]
    return out_i, out_m


def _retexture(images: np.ndarray, masks: np.ndarray, families: tuple, rng: np.random.Generator,
               prob: float) -> None:
    """Replace the colours of a share ``prob`` of the sprites by a procedural pattern, keeping their shading
    (the pattern times the sprite's relative brightness). In place. Shape: images (N, S, S, 3) uint8;
    masks (N, S, S) bool"""
    from datamodules.backgrounds import procedural_background

    if prob <= 0:
        return
    S = images.shape[1]
    for k in np.flatnonzero(rng.random(len(images)) < prob):
        m = masks[k]
        if not m.any():
            continue
        pattern = procedural_background(rng, families[int(rng.integers(len(families)))], S).astype(np.float32)
        lum = images[k].astype(np.float32).mean(axis=2, keepdims=True)
        shade = lum / max(float(lum[m].mean()), 1.0)
        images[k][m] = np.clip(pattern * shade, 0, 255).astype(np.uint8)[m]


def compose(views: RenderedViews, sprites: Sprites, backgrounds: BackgroundSource | None, aug: AugmentConfig,
            rng: np.random.Generator) -> ComposedBatch:
    """Compose a batch: a background (photo or procedural; black for a share ``1 − background_prob``),
    with probability ``clutter_prob`` up to ``n_clutter`` sprites pasted on it (behind the object), the
    object under its mask, ``n_distractors`` sprites pasted in front at random offsets (centres within
    ± ``distractor_spread`` half images), then :func:`batch_augment`.

    Args:
        views: the batch's rendered views (B samples).
        sprites: at least ``B · (n_distractors + n_clutter)`` sprites, used in order.
        backgrounds: background source (None → black).

    Returns:
        :class:`ComposedBatch`.
    """
    B, S = len(views), views.image.shape[1]
    obj, target = to_tensor_images(views.image), to_tensor_images(views.target)
    mask, shift = torch.from_numpy(views.mask), torch.from_numpy(views.shift)
    if aug.reshift and aug.shift_px > 0 and B:
        shift_max = aug.shift_px * S / 128.0
        # the crop moved by +shift shows the object moved by -shift: translate by old - new
        move = np.rint(views.shift - rng.uniform(-shift_max, shift_max, (B, 2))).astype(int)
        obj, mask = _translate(obj, mask, move)
        shift = shift - torch.from_numpy(move)
    bg = np.zeros((B, S, S, 3), np.uint8)
    for b in range(B):
        if backgrounds is not None and rng.random() < aug.background_prob:
            bg[b] = backgrounds.sample(rng, S)
    background = to_tensor_images(bg)
    n, c = aug.n_distractors, aug.n_clutter
    per = n + c
    if per and len(sprites) < B * per:
        raise ValueError(f"compose needs {B * per} sprites for {B} samples × {per} sprites, got {len(sprites)}")
    images = to_tensor_images(sprites.image[: B * per]) if per else None
    masks = torch.from_numpy(sprites.mask[: B * per]) if per else None
    spread = aug.distractor_spread * S / 2
    if c:
        clutter = rng.random(B) < aug.clutter_prob
        counts = rng.integers(1, c + 1, B)
        offsets = np.rint(rng.uniform(-1, 1, (B, c, 2)) * spread).astype(int)
        junk = torch.zeros(S, S, dtype=torch.bool)
        for b in np.flatnonzero(clutter):
            for j in range(int(counts[b])):
                k = b * per + n + j
                _paste(background[b], junk, images[k], masks[k], int(offsets[b, j, 0]), int(offsets[b, j, 1]))
    canvas = torch.where(mask[:, None], obj, background)
    cover = torch.zeros(B, S, S, dtype=torch.bool)
    if n:
        offsets = np.rint(rng.uniform(-1, 1, (B, n, 2)) * spread).astype(int)
        for b in range(B):
            for j in range(n):
                k = b * per + j
                _paste(canvas[b], cover[b], images[k], masks[k], int(offsets[b, j, 0]), int(offsets[b, j, 1]))
    return ComposedBatch(
        input=batch_augment(canvas, aug, int(rng.integers(2**62))), composite=canvas, target=target,
        background=background, rotation=torch.from_numpy(views.rotation), object_mask=mask,
        occluder_mask=cover, shift=shift, scale=torch.from_numpy(views.scale))


@lru_cache(maxsize=8)
def _kornia_augmentation(brightness: float, contrast: float, saturation: float, hue: float, jitter_prob: float,
                         blur_sigma: tuple, blur_prob: float, noise_std: float, noise_prob: float) -> torch.nn.Module:
    """The photometric half of the augmentation as one kornia pipeline (HSV colour jitter, blur, noise)."""
    return torch.nn.Sequential(
        K.ColorJitter(brightness, contrast, saturation, hue, p=jitter_prob),
        K.RandomGaussianBlur((5, 5), blur_sigma, p=blur_prob),
        K.RandomGaussianNoise(std=noise_std, p=noise_prob if noise_std > 0 else 0.0),
    )


def batch_augment(images: Tensor, aug: AugmentConfig, seed: int) -> Tensor:
    """kornia.augmentation on a whole batch: colour jitter in HSV (brightness, contrast, saturation, hue in
    turns) with probability ``jitter_prob``, Gaussian blur (5×5, σ in ``blur_sigma``) with ``blur_prob``,
    Gaussian noise (``noise_std``) with ``noise_prob``; one random draw per image, seeded with ``seed`` (the
    global RNG state is restored afterwards).

    Shape: (B, 3, S, S) in [0, 1] → (B, 3, S, S) in [0, 1]
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed) % 2**63)
        pipeline = _kornia_augmentation(aug.brightness, aug.contrast, aug.saturation, aug.hue, aug.jitter_prob,
                                        tuple(aug.blur_sigma), aug.blur_prob, aug.noise_std, aug.noise_prob)
        return pipeline(images.float()).clamp_(0.0, 1.0)


def fresh_batch(pr: PairRenderer, rng: np.random.Generator, n: int) -> ComposedBatch:
    """``n`` samples rendered and composed from scratch (no pools): held-out sets."""
    views = pr.render_views(rng, n)
    return compose(views, pr.render_sprites(rng, n * pr.aug.sprites_per_sample), pr.backgrounds, pr.aug, rng)


def background_batch(pr: PairRenderer, rng: np.random.Generator, n: int) -> Tensor:
    """``n`` crops with no target object: backgrounds of ``pr`` with clutter and occluder sprites pasted,
    colour-augmented as training inputs (for calibrating the failure threshold).

    Shape: → (n, 3, S, S) float32 in [0, 1]
    """
    S = pr.view.size
    empty = RenderedViews(np.zeros((n, 3, 3)), np.zeros((n, 2)), np.ones(n), np.zeros((n, S, S, 3), np.uint8),
                          np.zeros((n, S, S), bool), np.zeros((n, S, S, 3), np.uint8))
    aug = AugmentConfig(**{**pr.aug.__dict__, "background_prob": 1.0})
    return compose(empty, pr.render_sprites(rng, n * aug.sprites_per_sample), pr.backgrounds, aug, rng).input


class AEPairStream(IterableDataset):
    """An endless (or ``n_batches``-long) stream of whole batches ``(input, target)``.

    Use with ``DataLoader(stream, batch_size=None)``. The renderer (and the pools) live inside each worker.

    Args:
        obj, view, augment: see :class:`PairRenderer`.
        background_spec: kwargs of :meth:`BackgroundSource.from_config` (None → no photos).
        batch_size: images per batch.
        seed, rank: stream identity (combined with the worker id).
        n_batches: finite length (a fixed held-out set when set), None → endless.
        pool_size: rendered samples kept per worker (None → every sample rendered for its batch).
        pool_refresh: samples re-rendered per batch when pooled.

    Shape: yields (B, 3, S, S) float32, (B, 3, S, S) float32
    """

    def __init__(self, obj, view: CanonicalView, augment: AugmentConfig, background_spec: dict | None,
                 batch_size: int, seed: int, rank: int = 0, n_batches: int | None = None,
                 pool_size: int | None = None, pool_refresh: int | None = None) -> None:
        super().__init__()
        if pool_size is not None and not (int(pool_size) >= int(batch_size) and pool_refresh is not None
                                          and 1 <= int(pool_refresh) <= int(pool_size)):
            raise ValueError(f"data.pool_size must be >= batch_size ({batch_size}) and data.pool_refresh in "
                             f"[1, pool_size], got pool_size={pool_size}, pool_refresh={pool_refresh}")
        self.obj, self.view, self.augment, self.background_spec = obj, view, augment, background_spec
        self.batch_size, self.seed, self.rank, self.n_batches = int(batch_size), int(seed), int(rank), n_batches
        self.pool_size = None if pool_size is None else int(pool_size)
        self.pool_refresh = None if pool_refresh is None else int(pool_refresh)

    def pair_renderer(self, worker_id: int = 0) -> tuple[PairRenderer, np.random.Generator]:
        """A :class:`PairRenderer` and sample generator for one worker of this stream."""
        ss = np.random.SeedSequence([self.seed, self.rank, worker_id])
        pool_rng, rng = (np.random.default_rng(s) for s in ss.spawn(2))
        bgs = BackgroundSource.from_config(**self.background_spec) if self.background_spec is not None else None
        return PairRenderer(self.obj, self.view, self.augment, bgs, pool_rng), rng

    def batches(self, worker_id: int = 0, n_workers: int = 1) -> Iterator[ComposedBatch]:
        """This worker's share of the stream as :class:`ComposedBatch` es."""
        pr, rng = self.pair_renderer(worker_id)
        a, B = self.augment, self.batch_size
        views = None if self.pool_size is None else RingPool(pr.render_views(rng, self.pool_size))
        sprites = None
        per = a.sprites_per_sample
        if per and a.sprite_pool is not None:
            sprites = RingPool(pr.render_sprites(rng, a.sprite_pool))
        count = None if self.n_batches is None else len(range(worker_id, self.n_batches, n_workers))
        produced = 0
        while count is None or produced < count:
            if views is None:
                batch_views = pr.render_views(rng, B)
            else:
                if produced:
                    views.refresh(pr.render_views(rng, self.pool_refresh))
                batch_views = views.draw(rng, B)
            if sprites is None:
                batch_sprites = pr.render_sprites(rng, B * per)
            else:
                if produced:
                    sprites.refresh(pr.render_sprites(rng, a.sprite_refresh))
                batch_sprites = sprites.draw(rng, B * per, replace=len(sprites) < B * per)
            yield compose(batch_views, batch_sprites, pr.backgrounds, a, rng)
            produced += 1

    def __iter__(self):
        info = get_worker_info()
        worker_id, n_workers = (info.id, info.num_workers) if info is not None else (0, 1)
        for batch in self.batches(worker_id, n_workers):
            yield batch.input, batch.target


def benchmark_stream(stream: AEPairStream, n_batches: int = 5) -> dict:
    """Samples per second of one worker (render + compose + augment) after the first batch (which fills
    the pools), and the first batch's seconds."""
    it = iter(stream)
    t = time.perf_counter()
    next(it)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(n_batches):
        next(it)
    dt = time.perf_counter() - t
    return {"samples_per_s": n_batches * stream.batch_size / dt, "first_batch_s": first,
            "batch_size": stream.batch_size, "n_batches": n_batches, "size": stream.view.size,
            "pool_size": stream.pool_size, "pool_refresh": stream.pool_refresh,
            "sprite_pool": stream.augment.sprite_pool}
