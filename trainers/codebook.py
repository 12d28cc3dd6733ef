"""Hydra entry point for codebooks: build on demand, evaluate rotation lookup, benchmark.

    python -m trainers.codebook object=default preset=cpu action=build [rebuild=true] [codebook.grid_step_deg=5]
        # a codebook it builds is evaluated too (its lookup and failure threshold), unless codebook.evaluate=false
    python -m trainers.codebook object=default preset=cpu action=evaluate   # → lookup.json beside the codebook
    python -m trainers.codebook object=default preset=cpu action=bench      # → outputs/bench/autoencoder.json

Uses the encoder at ``encoder`` (default ``paths.models/encoder.pt``) and the codebook at ``codebook.path``.
A saved codebook whose provenance key (mesh, view, grid, render settings, encoder weights) differs is
refused unless ``rebuild=true``.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from datamodules.backgrounds import BackgroundSource
from datamodules.ae_stream import (AEPairStream, AugmentConfig, PairRenderer, background_batch, benchmark_stream,
                                   fresh_batch)
from rbpf.autoencoder import AutoEncoder, load_encoder, topk_l2_loss
from rbpf.codebook import (Codebook, CanonicalView, best_similarities, build_codebook, calibrate_lost_threshold,
                           canonical_poses, codebook_key, codebook_spread, collapse_warning, encode_images,
                           load_or_build, lookup_accuracy, to_tensor_images)
from rbpf.io import write_text
from rbpf.rotations import EulerGrid
from trainers.jobs import build_object, run_task

log = logging.getLogger(__name__)

__all__ = ["main", "pair_renderer", "build_and_save", "heldout_renderer", "lookup_sets", "evaluate",
           "evaluate_and_save", "needs_calibration", "symmetry_tag", "lookup_is_current", "bench", "HELDOUT_AUGMENT"]


def pair_renderer(cfg: DictConfig, obj, view: CanonicalView, seed_offset: int = 200_000) -> tuple[PairRenderer, np.random.Generator]:
    """A main-process :class:`PairRenderer` (its renderer is shared by codebook building and evaluation)."""
    d = cfg.data
    backgrounds = None if d.backgrounds is None else OmegaConf.to_container(d.backgrounds, resolve=True)
    stream = AEPairStream(obj, view, AugmentConfig(**OmegaConf.to_container(d.augment, resolve=True)), backgrounds,
                          1, int(cfg.seed) + seed_offset)
    return stream.pair_renderer(0)


def build_and_save(cfg: DictConfig, obj, view: CanonicalView, encoder: AutoEncoder, rebuild: bool = False,
                   pr: PairRenderer | None = None) -> tuple[Codebook, PairRenderer]:
    """Load the codebook at ``codebook.path`` when its key matches, else build it (when ``rebuild`` or
    absent) and save it."""
    pr = pr if pr is not None else pair_renderer(cfg, obj, view)[0]
    grid = EulerGrid(float(cfg.codebook.grid_step_deg))
    key = codebook_key(obj, view, grid, encoder)
    book = load_or_build(cfg.codebook.path, key, lambda: build_codebook(
        encoder, pr.renderer, obj, grid, view, int(cfg.codebook.batch_size), cfg.codebook.device), rebuild=rebuild)
    return book, pr


#: How the held-out set differs from training beyond its backgrounds: more crop jitter, a wider zoom range.
HELDOUT_AUGMENT = {"shift_px": 8.0, "scale_range": (0.95, 1.05)}


def heldout_renderer(pr: PairRenderer, cfg: DictConfig) -> PairRenderer:
    """A :class:`PairRenderer` drawing only on what training never sees — the held-out photos and
    procedural families of :class:`datamodules.backgrounds.BackgroundSource.heldout` — with the training
    occluders, clutter, lights and colour augmentation, more crop jitter and zoom (:data:`HELDOUT_AUGMENT`),
    and a background on every sample. Shares ``pr``'s renderer (one GL context)."""
    aug = AugmentConfig(**{**OmegaConf.to_container(cfg.data.augment, resolve=True), **HELDOUT_AUGMENT,
                           "background_prob": 1.0})
    held = PairRenderer(pr.obj, pr.view, aug, BackgroundSource.heldout(), np.random.default_rng(int(cfg.seed) + 400_000))
    held._renderer = pr.renderer
    return held


def lookup_sets(pr: PairRenderer, rng: np.random.Generator, n: int, heldout: PairRenderer | None = None) -> dict:
    """Held-out views at random rotations, rendered afresh: ``clean`` (canonical view: the reconstruction
    targets), ``augmented`` (random lights, crop jitter, background, occluder sprites and colour
    augmentation, as in training) and, with ``heldout``, ``heldout`` (the same over backgrounds training
    never used, see :func:`heldout_renderer`).

    Returns:
        ``{name: (images (n, 3, S, S), rotations (n, 3, 3))}``
    """
    batch = fresh_batch(pr, rng, n)
    sets = {"clean": (batch.target, batch.rotation), "augmented": (batch.input, batch.rotation)}
    if heldout is not None:
        held = fresh_batch(heldout, rng, n)
        sets["heldout"] = (held.input, held.rotation)
    return sets


def evaluate(cfg: DictConfig, obj, view: CanonicalView, encoder: AutoEncoder, book: Codebook,
             pr: PairRenderer) -> dict:
    """Everything training reports about an encoder + codebook: lookup accuracy within
    ``codebook.eval_threshold_deg`` (symmetry-aware) on ``clean``, ``augmented`` and ``heldout`` views;
    the codebook's spread (:func:`rbpf.codebook.codebook_spread`, with a collapse warning); and the
    calibrated failure threshold: best similarity of held-out object views vs held-out background-only crops
    (:func:`rbpf.codebook.calibrate_lost_threshold`)."""
    rng = np.random.default_rng(int(cfg.seed) + 300_000)
    n = int(cfg.codebook.eval_n)
    held = heldout_renderer(pr, cfg)
    result = {}
    for name, (images, R) in lookup_sets(pr, rng, n, held).items():
        r = lookup_accuracy(encoder, book, images, R, float(cfg.codebook.eval_threshold_deg), symmetry=obj.symmetry)
        result[name] = {k: v for k, v in r.items() if k not in ("errors_deg", "similarities")}
        if name == "heldout":
            object_scores = r["similarities"]
    _, background_scores = best_similarities(encoder, book, background_batch(held, rng, n))
    result["lost_threshold"] = calibrate_lost_threshold(object_scores, background_scores.numpy())
    result["spread"] = codebook_spread(book.codes)
    warning = collapse_warning(result["spread"], f"{obj.name}")
    result["collapsed"] = warning is not None
    if warning:
        log.warning(warning)
    return result


def symmetry_tag(symmetry) -> dict:
    """What a lookup's errors depend on besides the encoder and codebook: the object's symmetry (kind, axis and
    transforms, rounded to µm / 1e-6), in plain JSON."""
    axis = None if symmetry.axis is None else [round(float(v), 6) for v in symmetry.axis]
    return {"kind": symmetry.kind, "axis": axis, "transforms": np.round(symmetry.transforms, 6).tolist()}


def lookup_is_current(book: Codebook, obj) -> bool:
    """Whether the lookup in ``book``'s meta was measured with ``obj``'s current symmetry (the train and codebook
    keys leave the symmetry out: it changes no weight and no code, only how lookup errors are counted)."""
    return "lookup" in book.meta and book.meta.get("lookup_symmetry") == symmetry_tag(obj.symmetry)


def evaluate_and_save(cfg: DictConfig, obj, view: CanonicalView, encoder: AutoEncoder, book: Codebook,
                      pr: PairRenderer) -> dict:
    """:func:`evaluate`, written to ``lookup.json`` beside the codebook (so a training into another models folder
    never overwrites it) and into the codebook's meta (``lookup``, ``spread``, ``lost_threshold``: what the
    tracker uses by default), re-saved at ``codebook.path``."""
    result = evaluate(cfg, obj, view, encoder, book, pr)
    path = Path(cfg.codebook.path).parent / "lookup.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps({"object": obj.name, "preset": cfg.preset_name, "grid_step_deg": book.grid.step_deg,
                                "codebook_key": book.key, **result}, indent=2))
    book.meta.update(diameter=float(obj.diameter),  # what an older codebook lacks for its views' fill
                     lookup={k: result[k] for k in ("clean", "augmented", "heldout")}, spread=result["spread"],
                     lost_threshold=result["lost_threshold"]["lost_threshold"],
                     lost_calibration=result["lost_threshold"], collapsed=result["collapsed"],
                     lookup_symmetry=symmetry_tag(obj.symmetry))
    book.save(cfg.codebook.path)
    return result


def _step_time(model: AutoEncoder, batch: int, precision: str, steps: int = 4) -> float:
    model = model.to(memory_format=torch.channels_last).train()
    opt = torch.optim.Adam(model.parameters(), 2e-4)
    S = model.input_size
    x = torch.rand(batch, 3, S, S, generator=torch.Generator().manual_seed(0)).contiguous(memory_format=torch.channels_last)
    times = []
    for _ in range(steps + 1):
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16-mixed"):
            recon, _ = model(x)
            loss = topk_l2_loss(recon, x, 500)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return float(np.median(times[1:]))


def _train_stream(cfg: DictConfig, obj, view: CanonicalView, pooled: bool) -> AEPairStream:
    d = cfg.data
    backgrounds = None if d.backgrounds is None else OmegaConf.to_container(d.backgrounds, resolve=True)
    aug = OmegaConf.to_container(d.augment, resolve=True)
    if not pooled:
        aug["sprite_pool"] = None
    return AEPairStream(obj, view, AugmentConfig(**aug), backgrounds, int(d.batch_size), int(cfg.seed),
                        pool_size=d.pool_size if pooled else None, pool_refresh=d.pool_refresh if pooled else None)


def bench(cfg: DictConfig, obj, view: CanonicalView, subset: int = 1024) -> dict:
    """Training samples/s (render + compose + augment, one worker, as a DataLoader worker runs it: one
    thread) with this preset's pools and fully online, step time fp32 vs bf16 (this preset's network and
    the paper's 128² one), and codebook build speed on a subset of the 5° grid, extrapolated to all of it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    samples = {"online": benchmark_stream(_train_stream(cfg, obj, view, False), 3)}
    if cfg.data.pool_size is not None:
        samples["pooled"] = benchmark_stream(_train_stream(cfg, obj, view, True), 10)
    torch.set_num_threads(threads)
    out = {"object": obj.name, "preset": cfg.preset_name,
           "machine_note": f"2 shared CPU cores (other jobs running), EGL, {threads} torch threads; timings noisy",
           "train_samples_per_s_one_worker": samples}
    from trainers.train import _option

    d = cfg.data
    nets = {"preset": (AutoEncoder(int(cfg.model.input_size), list(cfg.model.channels), int(cfg.model.code_dim),
                                   cfg.model.norm, bool(_option(cfg, "model", "antialias"))),
                       int(d.batch_size)),
            "paper_128": (AutoEncoder(128), 16)}
    out["step_time_s"] = {name: {"batch": b, "input_size": m.input_size, "32-true": _step_time(m, b, "32-true"),
                                 "bf16-mixed": _step_time(m, b, "bf16-mixed")} for name, (m, b) in nets.items()}
    grid = EulerGrid(5.0)
    idx = torch.randperm(grid.size, generator=torch.Generator().manual_seed(0))[:subset]
    pr, _ = _train_stream(cfg, obj, view, False).pair_renderer(0)
    poses = canonical_poses(grid.matrices(torch.float64)[idx].numpy(), view)
    pr.renderer.render_many(obj, poses[:8], view.intrinsics)
    t = time.perf_counter()
    color = pr.renderer.render_many(obj, poses, view.intrinsics).color
    render_s = time.perf_counter() - t
    encoder = nets["preset"][0].eval()
    images = to_tensor_images(color)
    t = time.perf_counter()
    for part in images.split(256):
        encode_images(encoder, part)
    encode_s = time.perf_counter() - t
    out["codebook_5deg"] = {
        "measured_views": subset, "size": view.size, "renders_per_s": subset / render_s,
        "encodes_per_s": subset / encode_s, "grid_size": grid.size,
        "extrapolated_total_s": grid.size * (render_s + encode_s) / subset,
        "note": "extrapolated from the measured subset, not a full build; render and encode one after the other "
                "(a build encodes while it renders: on two cores its time is nearer the larger of the two)",
    }
    path = Path(cfg.paths.bench) / "autoencoder.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    return out


ACTIONS = ("build", "evaluate", "bench")


def codebook_task(cfg: DictConfig, run_dir: str | Path) -> dict:
    """``cfg.action`` on the object's codebook: ``build`` it (if missing or stale; then also evaluated, as
    ``evaluate``, while its meta lacks the calibrated failure threshold and ``codebook.evaluate`` is true),
    ``evaluate`` its lookup accuracy (building it first if needed), or ``bench`` the render / encode costs of
    building one.

    Returns:
        ``bench``: its timings; else ``codebook`` (path), ``grid_step_deg``, ``key`` and, when it evaluated
        (``evaluate``, or ``build`` of a codebook without its threshold), ``lookup``.
    """
    from trainers.train import build_view, resolve_threads, validate

    if cfg.action not in ACTIONS:
        raise ValueError(f"action must be one of {ACTIONS}, got action={cfg.action!r}")
    validate(cfg)  # the codebook's settings (grid, batch size, device, view) as training checks them
    threads = resolve_threads(cfg)
    if threads is not None:
        torch.set_num_threads(threads)
    obj = build_object(cfg.object)
    view = build_view(cfg, obj)
    if cfg.action == "bench":
        result = bench(cfg, obj, view)
        log.info("bench\n%s", json.dumps(result, indent=2))
        return result
    encoder = load_encoder(cfg.encoder)
    if encoder.input_size != view.size:
        raise ValueError(f"encoder {cfg.encoder} takes {encoder.input_size}² inputs but model.input_size is "
                         f"{view.size}; pick the preset it was trained with")
    book, pr = build_and_save(cfg, obj, view, encoder, rebuild=bool(cfg.rebuild))  # CodebookMismatchError: one line
    log.info(f"codebook {cfg.codebook.path}: {book.grid}, key {book.key[:12]}…")
    out = {"codebook": str(cfg.codebook.path), "grid_step_deg": book.grid.step_deg, "key": book.key}
    if cfg.action == "evaluate" or (needs_calibration(book) and cfg.codebook.evaluate):
        if cfg.action == "build":  # a new codebook is no use to the tracker without its own failure threshold
            log.info("codebook %s has no calibrated lost_threshold: evaluating it (codebook.evaluate=false skips "
                     "this)", cfg.codebook.path)
        out["lookup"] = evaluate_and_save(cfg, obj, view, encoder, book, pr)
        log.info("lookup\n%s", json.dumps(out["lookup"], indent=2))
    return out


def needs_calibration(book: Codebook) -> bool:
    """Whether ``book`` lacks the failure threshold that :func:`evaluate_and_save` calibrates (a codebook just
    built, or one built with ``codebook.evaluate=false``): the tracker would fall back to
    :data:`rbpf.filter.rbpf.FALLBACK_LOST_THRESHOLD`."""
    return book.meta.get("lost_threshold") is None


@hydra.main(config_path="../conf", config_name="codebook", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """:func:`codebook_task` under the failure policy of :func:`trainers.jobs.run_task` (one-line errors, a
    run manifest, a multirun that goes on past a failed job)."""
    hc = HydraConfig.get()
    code, _ = run_task("codebook", codebook_task, cfg, hc.runtime.output_dir, hc.mode == RunMode.MULTIRUN)
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
