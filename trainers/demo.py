"""The main job (``make demo``): on the embedded default object, train the encoder (or reuse a cached one whose
provenance key matches), build its codebook, render a synthetic sequence, track it with several filter
variants and write ``outputs/demo/report.md`` with the comparison table, AUC curves, a rotation-distribution
plot and an overlay GIF.

    python -m trainers.demo [--preset cpu] [--object default] [--variants single_frame rgb rgbd]
                            [--train KEY=VALUE ...] [--track KEY=VALUE ...] [--out outputs/demo]

It composes the same Hydra configs as ``trainers.train`` and ``trainers.track`` (``--train`` / ``--track``
add overrides to each), so the report's numbers are what those entry points give.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from rbpf import viz
from trainers.jobs import one_line

__all__ = ["compose_config", "report_table", "write_report", "main"]

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
COLUMNS = (("add_auc", "ADD AUC"), ("adds_auc", "ADD-S AUC"), ("add_acc_10", "ADD < 0.1d"),
           ("rot_err_deg", "rot. err. (°, median)"), ("trans_err_cm", "trans. err. (cm, median)"),
           ("n_lost", "lost frames"), ("reinit_count", "re-inits"), ("fps", "fps"))


def compose_config(name: str, overrides: list[str]) -> DictConfig:
    """Compose ``conf/<name>.yaml`` with command-line style overrides, as the entry point would."""
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose(name, overrides=overrides)


def _cell(key: str, value) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if key == "add_acc_10":
        return f"{100 * value:.1f} %"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def report_table(results: dict[str, dict]) -> str:
    """Markdown table: one row per variant, the columns of :data:`COLUMNS`."""
    lines = ["| variant | " + " | ".join(title for _, title in COLUMNS) + " |",
             "|---|" + "|".join("---:" for _ in COLUMNS) + "|"]
    for variant, m in results.items():
        lines.append(f"| {variant} | " + " | ".join(_cell(k, m.get(k)) for k, _ in COLUMNS) + " |")
    return "\n".join(lines)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def write_report(out: Path, train_metrics: dict, results: dict[str, dict], wall_s: dict[str, float],
                 figures: dict[str, str], preset: str, object_name: str) -> Path:
    """Write ``out/report.md`` from the training metrics, the per-variant tracking metrics and the figures."""
    lookup = train_metrics.get("lookup", {})
    lookup_line = ", ".join(f"{name}: {100 * v['share_within']:.1f} % within {v['threshold_deg']:g}°"
                            for name, v in lookup.items() if isinstance(v, dict) and "share_within" in v)
    first = next(iter(results.values()), {})
    lines = [
        f"# PoseRBPF demo — object `{object_name}`, preset `{preset}`",
        "",
        f"Machine: {_machine()}. Wall time: {wall_s['total']:.0f} s in all "
        f"(training + codebook {wall_s['train']:.0f} s, tracking {wall_s['track']:.0f} s).",
        "",
        "## Encoder and codebook",
        "",
        f"- {'Reused the cached encoder (provenance key matched)' if train_metrics.get('reused') else 'Trained'}: "
        f"{train_metrics.get('global_step', '?')} steps; held-out top-k loss "
        f"{_cell('x', train_metrics.get('heldout_loss_initial'))} → {_cell('x', train_metrics.get('heldout_loss_final'))}.",
        f"- Codebook lookup on held-out renders ({lookup_line}; `heldout`: backgrounds training never used)."
        if lookup_line else "- Codebook built.",
        *([f"- Codebook spread: 1st / 50th / 99th percentile of pairwise code cosines "
           f"{sp['cosine_p01']:.2f} / {sp['cosine_p50']:.2f} / {sp['cosine_p99']:.2f}" + (
               " — **collapsed**" if sp["cosine_p01"] > 0.9 else "") + "."]
          if (sp := lookup.get("spread") or train_metrics.get("spread")) else []),
        *([f"- Failure threshold calibrated for this object: best similarity < {lt['lost_threshold']:.3f} → lost "
           f"(balanced error {100 * lt['balanced_error']:.1f} % between held-out object views and background crops)."]
          if isinstance(lt := lookup.get("lost_threshold"), dict) else []),
        f"- Files: `{train_metrics.get('encoder', '')}`, `{train_metrics.get('codebook', '')}`.",
        "",
        "## Tracking the synthetic sequence",
        "",
        f"Sequence: `{first.get('sequence', '')}` ({first.get('n_frames_tracked', '?')} frames, with a span of full "
        "occlusion). Boxes for (re-)initialisation come from the annotated 2D box of the object (a detector "
        "stand-in, amodal by default; none while it is hidden); "
        "ground-truth poses are used only for scoring. ADD / ADD-S AUC as in the YCB-Video toolbox (≤ 10 cm, "
        "×100); ADD < 0.1d is the share of frames with ADD below 10 % of the object diameter.",
        "",
        report_table(results),
        "",
    ]
    captions = {"auc": "ADD accuracy–threshold curves", "coverage": "Rotation coverage percentiles",
                "distribution": "Rotation distribution of one frame", "overlay": "Overlay (GT box red, particle "
                "RoIs green, model at the estimate)"}
    for key, caption in captions.items():
        if key in figures:
            lines += [f"### {caption}", "", f"![{caption}]({figures[key]})", ""]
    lines += ["Run folders (config, estimates.csv in BOP format, metrics.json, diagnostics.csv): "
              + ", ".join(f"`{m.get('run_dir', '')}`" for m in results.values()), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    from trainers.track import track
    from trainers.train import train

    parser = argparse.ArgumentParser(prog="python -m trainers.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--object", default="default")
    parser.add_argument("--variants", nargs="+", default=["single_frame", "rgb", "rgbd"])
    parser.add_argument("--train", nargs="*", default=[], metavar="KEY=VALUE", help="extra trainers.train overrides")
    parser.add_argument("--track", nargs="*", default=[], metavar="KEY=VALUE", help="extra trainers.track overrides")
    parser.add_argument("--out", default="outputs/demo")
    args = parser.parse_args(argv)

    try:
        return _demo(args, train, track)
    except Exception as exc:  # the one-line error a user reads, as every entry point gives it
        print(f"demo: {one_line(exc)}", file=sys.stderr)
        return 1


def _demo(args, train, track) -> int:
    from trainers.track import validate

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    common = [f"object={args.object}", f"preset={args.preset}"]
    train_cfg = compose_config("train", common + args.train)
    track_cfgs = {}  # composed and checked before training: a misspelt variant or override fails in a second
    for variant in args.variants:
        overlay = ["output.save_overlay=true", "output.overlay_format=gif"] if variant == args.variants[-1] else []
        track_cfgs[variant] = compose_config("track", common + [f"filter={variant}", "data=synthetic"] + overlay
                                             + args.track)
        validate(track_cfgs[variant])
    print(f"[demo] 1/3 encoder + codebook ({args.object}, preset {args.preset})", flush=True)
    train_metrics = train(train_cfg, Path(train_cfg.paths.outputs) / "train" / args.object / args.preset)
    train_s = time.perf_counter() - start

    results: dict[str, dict] = {}
    print(f"[demo] 2/3 tracking with {', '.join(args.variants)}", flush=True)
    for variant, cfg in track_cfgs.items():
        run_dir = out / "runs" / variant
        if run_dir.exists():
            shutil.rmtree(run_dir)
        metrics = track(cfg, run_dir)
        metrics["run_dir"] = str(run_dir)
        results[variant] = metrics
    track_s = time.perf_counter() - start - train_s

    print("[demo] 3/3 report", flush=True)
    figures: dict[str, str] = {}
    curves = {v: np.load(out / "runs" / v / "distances.npz")["add"] for v in results}
    viz.plot_auc_curves(curves, out / "auc_add.png", "ADD", aucs={v: m["add_auc"] for v, m in results.items()})
    figures["auc"] = "auc_add.png"
    coverage = {}
    for v, m in results.items():
        cov = m.get("coverage") or {}
        if "filter" in cov:
            coverage[f"{v} (20°)"] = (cov["percentiles"], cov["filter"]["20deg"])
            if not any(k.startswith("Gaussian") for k in coverage):
                coverage["Gaussian around the estimate (20°)"] = (cov["percentiles"], cov["gaussian_baseline"]["20deg"])
    if coverage:
        viz.plot_coverage_curves(coverage, out / "coverage.png")
        figures["coverage"] = "coverage.png"
    for v in reversed(list(results)):
        src = out / "runs" / v / "rotation_distribution.png"
        if src.is_file():
            shutil.copy(src, out / "rotation_distribution.png")
            figures["distribution"] = "rotation_distribution.png"
            break
    gif = out / "runs" / args.variants[-1] / "overlay.gif"
    if gif.is_file():
        shutil.copy(gif, out / "overlay.gif")
        figures["overlay"] = "overlay.gif"
    wall = {"train": train_s, "track": track_s, "total": time.perf_counter() - start}
    report = write_report(out, train_metrics, results, wall, figures, args.preset, args.object)
    (out / "summary.json").write_text(json.dumps({"wall_s": wall, "variants": {
        v: {k: m.get(k) for k, _ in COLUMNS} for v, m in results.items()}}, indent=2, default=str))
    print("\n" + report_table(results) + "\n")
    print(f"[demo] done in {wall['total']:.0f} s — report: {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
