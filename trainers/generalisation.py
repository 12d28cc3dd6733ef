"""Benchmark: does the encoder recipe generalise? For each object, train its encoder (or reuse the saved one
whose train key matches), report codebook lookup on clean, training-like and held-out views (backgrounds
training never used), then track synthetic sequences rendered over held-out backgrounds with the
single-frame baseline, RGB and RGB-D, and write one table.

    python -m trainers.generalisation [--objects default banana foam_brick gelatin_box power_drill mustard fuze]
        [--preset cpu] [--seeds 0] [--train KEY=VALUE ...] [--track KEY=VALUE ...] [--out outputs/bench]
        [--no-track]

Besides the table, one factor at a time (:func:`lookup_factors`): lookup with every augmentation off but
random lights, then each augmentation alone — which of shift, zoom, occluders, colour, training or held-out
backgrounds costs the encoder its lookup; and the lookup of crops off the object's centre by exactly 0–4 px
(:func:`shift_profile`). Writes ``<out>/generalisation.json`` and ``<out>/generalisation.md``. Minutes per object with the cpu
preset (training dominates); not part of ``make test``. Objects of ``conf/object/`` whose mesh is missing
(../shared absent) are reported as skipped.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "run_object", "table", "lookup_factors", "factor_table", "shift_profile", "shift_table",
           "translate_images", "sequence_depth_profile", "ISOLATED", "DEPTH_FACTORS", "SHIFT_PROFILE_PX"]

VARIANTS = ("single_frame", "rgb", "rgbd")

#: Every augmentation off: a centred crop at the canonical scale, black background, no occluders or clutter,
#: no colour jitter, blur or noise. The input views keep their random lights.
ISOLATED = {"shift_px": 0.0, "reshift": False, "scale_range": (1.0, 1.0), "n_distractors": 0, "n_clutter": 0,
            "background_prob": 0.0, "jitter_prob": 0.0, "noise_prob": 0.0, "blur_prob": 0.0}


def lookup_factors(cfg, obj, view, encoder, book, n: int = 200, seed: int = 7) -> dict:
    """Lookup within ``codebook.eval_threshold_deg`` (symmetry-aware) on ``n`` views with one augmentation at a
    time on top of :data:`ISOLATED`: the training's shift, the held-out shift and zoom
    (:data:`trainers.codebook.HELDOUT_AUGMENT`), the training's occluders, its colour / blur / noise, the training
    backgrounds, the held-out backgrounds; and everything at once (the ``heldout`` set of training's report).
    Every factor sees the same rotations (one seed), so the shares compare pairwise.

    Returns:
        ``{factor: share within the threshold}``
    """
    import torch
    from omegaconf import OmegaConf

    from datamodules.backgrounds import BackgroundSource
    from datamodules.ae_stream import AugmentConfig, PairRenderer, fresh_batch
    from rbpf.codebook import lookup_accuracy
    from trainers.codebook import HELDOUT_AUGMENT, pair_renderer

    pr, _ = pair_renderer(cfg, obj, view)
    base = OmegaConf.to_container(cfg.data.augment, resolve=True)
    held = BackgroundSource.heldout()
    factors = {
        "lights only": ({}, None),
        "shift (training)": ({"shift_px": base["shift_px"]}, None),
        "shift (held-out)": ({"shift_px": HELDOUT_AUGMENT["shift_px"]}, None),
        "zoom (held-out)": ({"scale_range": HELDOUT_AUGMENT["scale_range"]}, None),
        "occluders": ({"n_distractors": base["n_distractors"]}, None),
        "colour, blur, noise": ({k: base[k] for k in ("jitter_prob", "noise_prob", "blur_prob")}, None),
        "training backgrounds": ({"background_prob": 1.0}, pr.backgrounds),
        "held-out backgrounds": ({"background_prob": 1.0}, held),
        "held-out, all": ({**base, **HELDOUT_AUGMENT, "background_prob": 1.0}, held),
    }
    out = {}
    for name, (over, backgrounds) in factors.items():
        aug = AugmentConfig(**{**base, **ISOLATED, **over})
        p = PairRenderer(obj, view, aug, backgrounds, np.random.default_rng(seed))
        p._renderer = pr.renderer  # one GL context
        batch = fresh_batch(p, np.random.default_rng(seed + 1), n)
        r = lookup_accuracy(encoder, book, batch.input, torch.as_tensor(batch.rotation),
                            float(cfg.codebook.eval_threshold_deg), symmetry=obj.symmetry)
        out[name] = r["share_within"]
    return out


#: Crop shifts of :func:`shift_profile`, whole pixels at the network's input size.
SHIFT_PROFILE_PX = (0, 1, 2, 3, 4)


def translate_images(images, dx, dy):
    """Each image moved by whole pixels, ``dx[i]`` right and ``dy[i]`` down, black where nothing moved in. Over a
    black background this is the image a crop moved the other way shows (a pinhole camera's shifted principal
    point; ``tests/test_generalisation_parts.py`` renders both).

    Shape: images (B, C, H, W); dx, dy (B,) int → (B, C, H, W)
    """
    import torch

    out = torch.zeros_like(images)
    H, W = images.shape[-2:]
    for i, (x, y) in enumerate(zip(torch.as_tensor(dx).tolist(), torch.as_tensor(dy).tolist())):
        if abs(x) < W and abs(y) < H:
            out[i, :, max(y, 0):H + min(y, 0), max(x, 0):W + min(x, 0)] = \
                images[i, :, max(-y, 0):H + min(-y, 0), max(-x, 0):W + min(-x, 0)]
    return out


def shift_profile(encoder, book, images, rotations, threshold_deg: float, symmetry=None,
                  shifts=SHIFT_PROFILE_PX, seed: int = 9) -> dict:
    """Lookup within ``threshold_deg`` (symmetry-aware) of views over black whose crop is off the object's centre
    by exactly ``s`` pixels, for each ``s`` of ``shifts``, each view along one of the four axis directions (drawn
    once from ``seed``, the same for every ``s``): how fast the lookup decays as a RoI leaves the object's centre.
    The held-out set's shift (:data:`trainers.codebook.HELDOUT_AUGMENT`, ±8 px at 128²) spreads its views over
    this whole range at 64².

    Returns:
        ``{str(s): share within the threshold}``

    Shape: images (N, 3, S, S) over black; rotations (N, 3, 3)
    """
    import torch

    from rbpf.codebook import lookup_accuracy

    direction = torch.from_numpy(np.random.default_rng(seed).integers(4, size=len(images)))
    ux, uy = torch.tensor([1, -1, 0, 0])[direction], torch.tensor([0, 0, 1, -1])[direction]
    return {str(s): lookup_accuracy(encoder, book, translate_images(images, ux * int(s), uy * int(s)),
                                    torch.as_tensor(rotations), float(threshold_deg), symmetry=symmetry)["share_within"]
            for s in shifts}


def _shift_profile_for(cfg, obj, view, encoder, book, n: int = 100, seed: int = 7) -> dict:
    """:func:`shift_profile` of ``n`` views with every augmentation off (:data:`ISOLATED`) but random lights."""
    from omegaconf import OmegaConf

    from datamodules.ae_stream import AugmentConfig, PairRenderer, fresh_batch

    aug = AugmentConfig(**{**OmegaConf.to_container(cfg.data.augment, resolve=True), **ISOLATED})
    p = PairRenderer(obj, view, aug, None, np.random.default_rng(seed))  # no photos, no occluders to load
    try:
        batch = fresh_batch(p, np.random.default_rng(seed + 1), n)
    finally:
        p.renderer.close()
    return shift_profile(encoder, book, batch.input, batch.rotation, float(cfg.codebook.eval_threshold_deg),
                         obj.symmetry)


def _depth_profile_for(common: list[str], track_overrides: list[str], seed: int, obj, encoder, book) -> dict | None:
    """The trained encoder's :func:`sequence_depth_profile` on the first tracking sequence (the overrides in the
    tracking runs' order, so the same sequence; rendered, or read from the sequence cache); None, with a
    message, when the object is hidden in every profiled frame."""
    from datamodules.synthetic import synthetic_scene
    from trainers.demo import compose_config
    from trainers.track import sequence_config

    tcfg = compose_config("track", common + ["data=synthetic", f"data.seed={seed}"] + track_overrides)
    scene = synthetic_scene(sequence_config(tcfg), obj, tcfg.paths.sequences)
    try:
        return sequence_depth_profile(encoder, book, scene, min_visib_fract=float(tcfg.boxes.min_visib_fract))
    except ValueError as exc:
        print(f"[generalisation] {obj.name}: no depth profile: {exc}", flush=True)
        return None


def _score_key(symmetric: bool) -> str:
    return "adds_auc" if symmetric else "add_auc"


#: Depth factors of :func:`sequence_depth_profile`: the RoI of the true translation scaled along its ray.
DEPTH_FACTORS = (0.55, 0.65, 0.75, 0.85, 0.93, 1.0, 1.07, 1.15, 1.3)


def sequence_depth_profile(encoder, book, scene_dir, obj_id: int = 1, frames=(0, 10, 20, 30),
                           factors=DEPTH_FACTORS, min_visib_fract: float = 0.1) -> dict:
    """:func:`rbpf.codebook.depth_profile` at the true translation of ``obj_id`` in ``frames`` of a BOP scene:
    where the RGB filter's translation likelihood puts the object's depth (1 = the truth, below 1 nearer).
    Frames where less than ``min_visib_fract`` of the object is visible are left out.

    Returns:
        ``factors``; ``mean_best`` (best similarity per factor, mean over the frames); ``peak`` per frame (the
        factor of the best similarity) and ``peak_median``.
    """
    import torch

    from datamodules.bop import BopSequence
    from rbpf.codebook import depth_profile

    seq = BopSequence.from_scene_dir(scene_dir, obj_id=obj_id)
    f = torch.tensor(factors, dtype=torch.float32)
    profiles, peaks = [], []
    for i in frames:
        if i >= len(seq):
            continue
        frame = seq[i]
        ann = next((a for a in frame.objects if a.obj_id == obj_id), None)
        if ann is None or (ann.visib_fract is not None and ann.visib_fract < min_visib_fract):
            continue
        best = depth_profile(encoder, book, frame.image, frame.intrinsics.tensor(torch.float32),
                             torch.as_tensor(ann.pose[:3, 3], dtype=torch.float32), f)
        profiles.append(best.numpy())
        peaks.append(float(factors[int(best.argmax())]))
    if not profiles:
        raise ValueError(f"{scene_dir}: object {obj_id} is visible in none of the frames {list(frames)}")
    return {"factors": [float(v) for v in factors], "mean_best": [round(float(v), 4) for v in np.mean(profiles, axis=0)],
            "peak": peaks, "peak_median": round(float(np.median(peaks)), 3)}


def run_object(name: str, preset: str, seeds: list[int], train_overrides: list[str], track_overrides: list[str],
               out: Path, track_variants=VARIANTS) -> dict:
    """Train (or reuse) and evaluate one object; returns its row of the table."""
    from rbpf.api import load_models
    from trainers.demo import compose_config
    from trainers.jobs import build_object
    from trainers.track import track
    from trainers.train import build_view, train

    common = [f"object={name}", f"preset={preset}"]
    cfg = compose_config("train", common + train_overrides)
    t = time.perf_counter()
    metrics = train(cfg, Path(cfg.paths.outputs) / "train" / str(cfg.object.name) / preset)
    row = {"object": str(cfg.object.name), "train_s": time.perf_counter() - t, "reused": bool(metrics.get("reused"))}
    lookup = metrics.get("lookup")
    if lookup is None:  # reused: read what training wrote with the codebook
        from rbpf.codebook import Codebook

        meta = Codebook.load(cfg.codebook.path).meta
        lookup = {**meta.get("lookup", {}), "spread": meta.get("spread", {}),
                  "lost_threshold": meta.get("lost_calibration", {})}
    for split in ("clean", "augmented", "heldout"):
        row[f"lookup_{split}"] = lookup.get(split, {}).get("share_within")
    # the factor and shift columns are measured now, at the config's threshold; a reused codebook's lookup columns
    # were measured at training time, at the threshold stored with them
    row["threshold_deg"] = float(cfg.codebook.eval_threshold_deg)
    row["lookup_threshold_deg"] = lookup.get("clean", {}).get("threshold_deg", row["threshold_deg"])
    row["spread_p01"] = lookup.get("spread", {}).get("cosine_p01")
    row["lost_threshold"] = lookup.get("lost_threshold", {}).get("lost_threshold")
    symmetric = cfg.object.symmetry is not None and cfg.object.symmetry.get("kind", "none") != "none"
    row["symmetric"] = bool(symmetric)
    key = _score_key(symmetric)
    obj = build_object(cfg.object)  # the trained encoder and codebook, loaded once for the factors and the profile
    encoder, book = load_models(cfg.paths.models, obj)
    row["factors"] = lookup_factors(cfg, obj, build_view(cfg, obj), encoder, book, int(cfg.codebook.eval_n))
    row["shift_profile"] = _shift_profile_for(cfg, obj, build_view(cfg, obj), encoder, book)
    row["depth_profile"] = (_depth_profile_for(common, track_overrides, seeds[0], obj, encoder, book)
                            if track_variants and seeds else None)
    row["depth_peak"] = row["depth_profile"]["peak_median"] if row["depth_profile"] else None
    for variant in track_variants:
        aucs, lost = [], []
        for seed in seeds:
            tcfg = compose_config("track", common + [f"filter={variant}", "data=synthetic", f"data.seed={seed}",
                                                     "output.plots=false", "track.progress=false"] + track_overrides)
            m = track(tcfg, out / "generalisation_runs" / row["object"] / variant / f"seed{seed}")
            aucs.append(m[key])
            lost.append(m.get("lost_visible_share"))
        row[f"{variant}_auc"] = float(np.mean(aucs))
        row[f"{variant}_lost"] = float(np.mean([x for x in lost if x is not None])) if any(x is not None for x in lost) else None
    for variant in set(VARIANTS) - set(track_variants):
        row[f"{variant}_auc"] = row[f"{variant}_lost"] = None
    row["metric"] = "ADD-S" if symmetric else "ADD"
    return row


def _within(rows: list[dict], key: str = "threshold_deg") -> str:
    """The rows' lookup threshold ``key`` (``threshold_deg``: the factor and shift columns', measured now;
    ``lookup_threshold_deg``: the lookup columns', stored with the codebook), e.g. ``15°`` or ``10° / 15°``."""
    values = sorted({r[key] for r in rows if r.get(key) is not None})
    return " / ".join(f"{v:g}°" for v in values) or "the codebook's threshold"


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def _num(x, fmt="{:.1f}") -> str:
    return "–" if x is None else fmt.format(x)


def table(rows: list[dict]) -> str:
    """The per-object table in markdown."""
    head = ("| object | lookup clean % | lookup aug. % | lookup held-out % | code p01 cos | lost thr. | depth peak × "
            "| metric | single-frame AUC | RGB AUC | RGB-D AUC | RGB lost % | RGB-D lost % |")
    lines = [head, "|---|" + "---:|" * 12]
    for r in rows:
        if r.get("skipped"):
            lines.append(f"| {r['object']} | skipped: {r['skipped']} |" + " |" * 11)
            continue
        lines.append(" | ".join([
            f"| {r['object']}", _pct(r["lookup_clean"]), _pct(r["lookup_augmented"]), _pct(r["lookup_heldout"]),
            _num(r["spread_p01"], "{:.2f}"), _num(r["lost_threshold"], "{:.2f}"), _num(r.get("depth_peak"), "{:.2f}"),
            r["metric"],
            _num(r["single_frame_auc"]), _num(r["rgb_auc"]), _num(r["rgbd_auc"]), _pct(r["rgb_lost"]),
            _pct(r["rgbd_lost"])]) + " |")
    return "\n".join(lines)


def shift_table(rows: list[dict]) -> str:
    """Lookup % per object and exact crop shift (:func:`shift_profile`) in markdown."""
    rows = [r for r in rows if r.get("shift_profile")]
    if not rows:
        return ""
    names = list(rows[0]["shift_profile"])
    lines = ["| object | " + " | ".join(f"{k} px" for k in names) + " |", "|---|" + "---:|" * len(names)]
    lines += [f"| {r['object']} | " + " | ".join(_pct(r["shift_profile"].get(k)) for k in names) + " |" for r in rows]
    return "\n".join(lines)


def factor_table(rows: list[dict]) -> str:
    """Lookup % per object and augmentation factor (:func:`lookup_factors`) in markdown."""
    rows = [r for r in rows if r.get("factors")]
    if not rows:
        return ""
    names = list(rows[0]["factors"])
    lines = ["| object | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    lines += [f"| {r['object']} | " + " | ".join(_pct(r["factors"].get(k)) for k in names) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trainers.generalisation", description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+",
                        default=["default", "banana", "foam_brick", "gelatin_box", "power_drill", "mustard", "fuze"])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], help="synthetic sequence seeds per object")
    parser.add_argument("--train", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--track", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", default="outputs/bench")
    parser.add_argument("--no-track", action="store_true", help="lookup and factors only, no tracking")
    args = parser.parse_args(argv)
    variants = () if args.no_track else VARIANTS
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.objects:
        print(f"[generalisation] {name}", flush=True)
        try:
            rows.append(run_object(name, args.preset, args.seeds, args.train, args.track, out, variants))
        except FileNotFoundError as exc:
            print(f"[generalisation] {name} skipped: {exc}", flush=True)
            rows.append({"object": name, "skipped": str(exc).splitlines()[0]})
        (out / "generalisation.json").write_text(json.dumps({"preset": args.preset, "seeds": args.seeds,
                                                             "train": args.train, "track": args.track,
                                                             "rows": rows}, indent=2))
        within = _within(rows)
        (out / "generalisation.md").write_text(
            f"# Generalisation (preset {args.preset}, sequence seeds {args.seeds})\n\n"
            f"Lookup within {_within(rows, 'lookup_threshold_deg')} (symmetry-aware).\n\n{table(rows)}\n\n"
            f"## Lookup within {within} %, one augmentation at a time\n\n{factor_table(rows)}\n\n"
            f"## Lookup within {within} %, crop off the object's centre by exactly (px at the input size; lights "
            f"only, over black)\n\n{shift_table(rows)}\n")
    print(table(rows))
    print(factor_table(rows))
    print(shift_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
