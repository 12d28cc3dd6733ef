"""Compare the runs of a Hydra multirun: a markdown table, a CSV, and one plot per swept override.

Usage::

    python -m trainers.compare outputs/multirun/2026-12-13/10-00-00-123456 [--metric add_auc] [--out DIR]

Each run folder of a sweep holds ``.hydra/overrides.yaml``, ``.hydra/config.yaml`` and the job's manifest
``run.json`` (:mod:`trainers.jobs`). Only a run whose manifest says ``complete`` for the config in its folder
counts (``ok``); failed, incomplete (killed / running), stale, corrupt and superseded runs (jobs of an earlier
sweep into the same folder, left behind by a later, smaller one) appear in the table with their status and are
left out of the plots and the means.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

__all__ = ["Run", "collect_runs", "split_overrides", "markdown_table", "summary_table", "write_csv", "plot_metric",
           "main", "REPLICATE_KEYS"]


@dataclass
class Run:
    """One job of a sweep: its folder, its overrides (``key=value``), status and scalar metrics."""

    path: Path
    overrides: dict[str, str]
    status: str
    metrics: dict[str, float] = field(default_factory=dict)
    error: str = ""
    sweep: dict | None = None  # the manifest's sweep identity (trainers.jobs.sweep_identity), if any

    @property
    def label(self) -> str:
        return " ".join(f"{k}={v}" for k, v in self.overrides.items()) or self.path.name


def _flatten(d: dict, prefix: str = "") -> dict[str, float]:
    flat: dict[str, float] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "/"))
        elif isinstance(value, bool):
            flat[name] = float(value)
        elif isinstance(value, (int, float)):
            flat[name] = float(value)
    return flat


def _read_overrides(run_dir: Path) -> dict[str, str]:
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return {}
    try:
        items = yaml.safe_load(path.read_text()) or []
    except yaml.YAMLError:
        items = None
    if not isinstance(items, list):
        raise ValueError(f"{path} is not a YAML list of overrides")
    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        out[key.lstrip("+~")] = value
    return out


def collect_runs(sweep_dir: str | Path) -> list[Run]:
    """Every job folder under ``sweep_dir`` (those with a ``.hydra`` folder), in job order.

    Raises:
        FileNotFoundError: ``sweep_dir`` does not exist or holds no Hydra job folder.
    """
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"compare: sweep folder {root} does not exist")
    job_dirs = sorted({p.parent.parent for p in root.rglob(".hydra/overrides.yaml")},
                      key=lambda p: (len(p.parts), str(p.parent), (0, int(p.name), "") if p.name.isdigit() else (1, 0, p.name)))
    if not job_dirs:
        raise FileNotFoundError(f"compare: no Hydra job folders (with .hydra/overrides.yaml) under {root}")
    runs = [_read_run(job) for job in job_dirs]
    latest: dict[str, int] = {}  # per sweep folder, the start of its last sweep
    for run in runs:
        if run.sweep:
            latest[run.sweep["dir"]] = max(latest.get(run.sweep["dir"], 0), int(run.sweep["started_ns"]))
    for run in runs:
        if run.sweep and int(run.sweep["started_ns"]) < latest[run.sweep["dir"]]:
            run.status, run.metrics = "superseded", {}
            run.error = "a job of an earlier sweep into the same folder (a later sweep ran there since)"
    return runs


def _read_run(job: Path) -> Run:
    """A job folder's status from its manifest (see :mod:`trainers.jobs`): ``ok`` only for a ``complete``
    manifest of the config the folder holds with readable metrics; else ``failed`` (with the error),
    ``incomplete`` (running, killed, or written before manifests), ``stale`` (the manifest is of another config)
    or ``corrupt`` (metrics unreadable)."""
    from omegaconf import OmegaConf

    from trainers.jobs import config_hash, read_manifest

    try:
        overrides = _read_overrides(job)
    except ValueError as err:
        return Run(job, {}, "corrupt", error=str(err))
    manifest = read_manifest(job)
    sweep = manifest.get("sweep") if manifest is not None else None
    if not (isinstance(sweep, dict) and isinstance(sweep.get("dir"), str) and isinstance(sweep.get("started_ns"), int)):
        sweep = None  # absent (older manifests, another sweeper) or malformed: never superseded
    if manifest is None or manifest.get("status") not in ("complete", "failed"):
        return Run(job, overrides, "incomplete", error="no finished run.json: killed or still running", sweep=sweep)
    if manifest["status"] == "failed":
        return Run(job, overrides, "failed", error=str(manifest.get("error", "")), sweep=sweep)
    config = job / ".hydra" / "config.yaml"
    try:
        stale = config.is_file() and config_hash(OmegaConf.load(config)) != manifest.get("config_hash")
    except Exception as err:  # yaml / OmegaConf parse errors
        return Run(job, overrides, "corrupt", error=f".hydra/config.yaml unreadable ({type(err).__name__})", sweep=sweep)
    if stale:
        return Run(job, overrides, "stale", error="run.json belongs to another config of this folder", sweep=sweep)
    try:
        metrics = json.loads((job / "metrics.json").read_text())
    except (OSError, ValueError) as err:
        return Run(job, overrides, "corrupt", error=f"metrics.json unreadable ({type(err).__name__})", sweep=sweep)
    if not isinstance(metrics, dict):
        return Run(job, overrides, "corrupt", error=f"metrics.json holds {type(metrics).__name__}, not an object",
                   sweep=sweep)
    return Run(job, overrides, "ok", _flatten(metrics), sweep=sweep)


def _metric_names(runs: list[Run], metrics: list[str] | None) -> list[str]:
    if metrics:
        return metrics
    names: list[str] = []
    for run in runs:
        names += [m for m in run.metrics if m not in names and "/" not in m]
    return names


def _fmt(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.4g}"


#: Overrides whose values are replicates (seeds, sequences), averaged over by :func:`summary_table`.
REPLICATE_KEYS = ("seed", "data.seed", "data.scene_id", "boxes.seed")


def split_overrides(runs: list[Run]) -> tuple[list[str], dict[str, str]]:
    """The swept override keys (more than one value over the runs, or missing from some) and the constant ones
    (``{key: value}``, the same in every run)."""
    keys = list(dict.fromkeys(k for r in runs for k in r.overrides))
    swept = [k for k in keys if len({r.overrides.get(k) for r in runs}) > 1]
    return swept, {k: runs[0].overrides[k] for k in keys if k not in swept}


def _constants_line(constant: dict[str, str]) -> list[str]:
    return [f"constant: {', '.join(f'{k}={v}' for k, v in constant.items())}", ""] if constant else []


def markdown_table(runs: list[Run], metrics: list[str] | None = None) -> str:
    """A markdown table: one row per run, a column per swept override and per metric, plus the status; the
    overrides every run shares are listed once above it."""
    names = _metric_names(runs, metrics)
    keys, constant = split_overrides(runs)
    header = keys + names + ["status"]
    lines = _constants_line(constant) + ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for run in runs:
        cells = [run.overrides.get(k, "") for k in keys] + [_fmt(run.metrics.get(m)) for m in names]
        status = run.status if run.status != "failed" else f"failed: {run.error.splitlines()[0] if run.error else ''}"
        lines.append("| " + " | ".join(cells + [status]) + " |")
    return "\n".join(lines)


def summary_table(runs: list[Run], metrics: list[str] | None = None, over=REPLICATE_KEYS) -> str | None:
    """Mean ± std (sample std, n − 1) of each metric over the replicates (the swept keys in ``over``: seeds,
    sequences) of every setting of the other swept keys, from the ``ok`` runs; ``n`` counts them. None when
    nothing is replicated."""
    swept, constant = split_overrides(runs)
    replicates = [k for k in swept if k in over]
    if not replicates:
        return None
    names, keys = _metric_names(runs, metrics), [k for k in swept if k not in over]
    groups: dict[tuple, list[Run]] = {}
    for run in runs:
        groups.setdefault(tuple(run.overrides.get(k, "") for k in keys), []).append(run)
    header = keys + names + ["n"]
    lines = _constants_line(constant) + [f"mean ± std over {', '.join(replicates)}", "",
                                         "| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for setting, members in groups.items():
        ok = [r for r in members if r.status == "ok"]
        cells = list(setting)
        for name in names:
            values = [r.metrics[name] for r in ok if name in r.metrics and math.isfinite(r.metrics[name])]
            if not values:
                cells.append("–")
            elif len(values) == 1:
                cells.append(_fmt(values[0]))
            else:
                mean = sum(values) / len(values)
                std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
                cells.append(f"{_fmt(mean)} ± {_fmt(std)}")
        lines.append("| " + " | ".join(cells + [f"{len(ok)}/{len(members)}"]) + " |")
    return "\n".join(lines)


def write_csv(runs: list[Run], path: str | Path, metrics: list[str] | None = None) -> Path:
    """Write the comparison as CSV (overrides, metrics, status, run folder)."""
    names = _metric_names(runs, metrics)
    keys = list(dict.fromkeys(k for r in runs for k in r.overrides))
    path = Path(path)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(keys + names + ["status", "run_dir"])
        for run in runs:
            writer.writerow([run.overrides.get(k, "") for k in keys] + [run.metrics.get(m, "") for m in names]
                            + [run.status, str(run.path)])
    return path


def _as_number(value: str) -> float | None:
    try:
        return float(value)
    except ValueError:
        return None


def plot_metric(runs: list[Run], metric: str, out_dir: str | Path) -> list[Path]:
    """For each swept override, plot ``metric`` against its values (one line per setting of the others).

    Numeric overrides give line plots on a numeric axis; others give points on a categorical axis.
    Returns the PNG paths written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in runs if r.status == "ok" and metric in r.metrics]
    if not ok:  # no run has it: no empty plots
        return []
    keys = list(dict.fromkeys(k for r in runs for k in r.overrides))
    swept = [k for k in keys if len({r.overrides.get(k) for r in runs}) > 1]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for key in swept:
        values = list(dict.fromkeys(r.overrides.get(key, "") for r in ok))
        numeric = all(_as_number(v) is not None for v in values)
        order = sorted(values, key=_as_number) if numeric else values
        groups: dict[str, list[Run]] = {}
        for r in ok:
            rest = " ".join(f"{k}={v}" for k, v in r.overrides.items() if k != key and k in swept)
            groups.setdefault(rest, []).append(r)
        fig, ax = plt.subplots(figsize=(6, 4))
        for rest, members in groups.items():
            members = sorted(members, key=lambda r: order.index(r.overrides.get(key, "")))
            xs = [(_as_number(r.overrides[key]) if numeric else order.index(r.overrides.get(key, ""))) for r in members]
            ax.plot(xs, [r.metrics[metric] for r in members], marker="o", label=rest or None)
        if not numeric:
            ax.set_xticks(range(len(order)), order)
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{metric.replace('/', '_')}_vs_{key.replace('/', '_')}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trainers.compare", description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", help="a Hydra multirun folder (outputs/multirun/<date>/<time>)")
    parser.add_argument("--metric", default=None, help="metric to plot against each swept override (default: "
                        "add_auc where the runs have it)")
    parser.add_argument("--metrics", nargs="*", default=None, help="columns of the table (default: all scalar ones)")
    parser.add_argument("--out", default=None, help="where to write compare.csv, compare.md and plots (default: sweep_dir)")
    args = parser.parse_args(argv)
    try:
        runs = collect_runs(args.sweep_dir)
    except FileNotFoundError as err:
        parser.exit(2, f"{err}\n")
    known = sorted({m for r in runs for m in r.metrics})  # every scalar, nested ones as a/b
    unknown = [m for m in [args.metric, *(args.metrics or [])] if m is not None and m not in known]
    if unknown and known:  # a typo would give an empty column or plot, not an error
        parser.exit(2, f"unknown metric {', '.join(map(repr, unknown))}: the runs of {args.sweep_dir} have "
                       f"{', '.join(known)}\n")
    metric = args.metric or "add_auc"  # (runs without ground truth have none: no plot)
    out = Path(args.out or args.sweep_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(runs, args.metrics)
    summary = summary_table(runs, args.metrics)
    if summary is not None:
        table = f"{summary}\n\nper run\n\n{table}"
    (out / "compare.md").write_text(table + "\n")
    write_csv(runs, out / "compare.csv", args.metrics)
    plots = plot_metric(runs, metric, out)
    print(table)
    failed = [r for r in runs if r.status != "ok"]
    if failed:
        print(f"\n{len(failed)} of {len(runs)} runs did not finish: " + ", ".join(f"{r.path.name} ({r.status})" for r in failed))
    print(f"\nwrote {out / 'compare.md'}, {out / 'compare.csv'}" + "".join(f", {p}" for p in plots))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
