"""Dataset tables in the paper's form, from per-instance scores of a whole split.

YCB-Video (the PoseCNN / PoseRBPF tables): per object the ADD and ADD-S AUC (:func:`rbpf.metrics.auc_ycbv`,
thresholds up to 10 cm) pooled over every scored instance of the object in every test video, an ``ALL`` row
pooled over every instance of every object, and the symmetric-object convention beside them (``ADD(-S)``: ADD-S
for the symmetric ids, ADD otherwise, pooled likewise). T-LESS: VSD recall (error < 0.3 for instances at least
10 % visible, :func:`rbpf.metrics.tless_vsd_recall`) per object and overall, when the scores carry VSD errors.

A score row is ``{scene_id, im_id, obj_id, add, adds, rot_err_deg, vsd, visib_fract}`` (metres; degrees for the
symmetry-aware rotation error, optional; ``inf`` / error 1 where no estimate scored the instance); the tables give
the median rotation error per object beside the AUCs, an instance without an estimate counted as ``inf`` as the
AUCs count it (so it reads ``inf`` when most instances have none), as the per-sequence metrics of
:func:`rbpf.evaluation.evaluate_sequence` count a visible frame without one. Rows of a job that failed carry ``failed: True``: they count as failures (an
instance the method did not deliver) and the job is listed under the table, never dropped.

Nothing here reads a config or a dataset.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from rbpf.io import atomic_path, json_safe, write_json, write_text
from rbpf.metrics import auc_ycbv, tless_vsd_recall

__all__ = ["YCBV_SYMMETRIC_IDS", "object_table", "table_markdown", "write_tables", "plot_object_curves"]

#: The symmetric objects of the YCB-Video tables (PoseCNN, PoseRBPF): 024_bowl, 036_wood_block,
#: 051_large_clamp, 052_extra_large_clamp, 061_foam_brick.
YCBV_SYMMETRIC_IDS = (13, 16, 19, 20, 21)

_COLUMNS = ("obj_id", "name", "n", "add_auc", "adds_auc", "metric", "auc_sym", "rot_err_median_deg", "vsd_recall",
            "failed_jobs")


def _summary(rows: Sequence[Mapping], symmetric: set[int]) -> dict:
    add = np.array([r["add"] for r in rows], dtype=np.float64)
    adds = np.array([r["adds"] for r in rows], dtype=np.float64)
    sym = np.where([int(r["obj_id"]) in symmetric for r in rows], adds, add) if rows else add
    rot = [float(r["rot_err_deg"]) for r in rows if r.get("rot_err_deg") is not None]
    out = {"n": len(rows), "add_auc": auc_ycbv(add), "adds_auc": auc_ycbv(adds), "auc_sym": auc_ycbv(sym),
           "rot_err_median_deg": float(np.median(rot)) if rot else None, "vsd_recall": None}
    if rows and any(r.get("vsd") is not None for r in rows):
        errors = [1.0 if r.get("vsd") is None else float(r["vsd"]) for r in rows]
        visib = [1.0 if r.get("visib_fract") is None else float(r["visib_fract"]) for r in rows]
        out["vsd_recall"] = 100.0 * tless_vsd_recall(errors, visib)
    return out


def object_table(scores: Sequence[Mapping], symmetric_ids: Sequence[int] = (), names: Mapping[int, str] | None = None,
                 failed_jobs: Sequence[Mapping] = ()) -> dict:
    """Per-object rows plus ``ALL`` from per-instance score rows (see the module docstring).

    Args:
        scores: one row per scored ground-truth instance.
        symmetric_ids: objects scored with ADD-S in the ``auc_sym`` column.
        names: display names per obj_id.
        failed_jobs: ``{scene_id, obj_id, error}`` of jobs that failed (their instances are in ``scores``
            with ``failed: True``).

    Returns:
        ``{"rows": [...], "all": {...}, "failed_jobs": [...], "symmetric_ids": [...]}``; AUCs and the VSD
        recall in percent.
    """
    symmetric = {int(i) for i in symmetric_ids}
    names = names or {}
    by_obj: dict[int, list] = defaultdict(list)
    for r in scores:
        by_obj[int(r["obj_id"])].append(r)
    failed_per_obj: dict[int, int] = defaultdict(int)
    for j in failed_jobs:
        failed_per_obj[int(j["obj_id"])] += 1
        by_obj.setdefault(int(j["obj_id"]), [])
    rows = []
    for obj_id in sorted(by_obj):
        row = {"obj_id": obj_id, "name": names.get(obj_id, f"obj_{obj_id:06d}"),
               "metric": "ADD-S" if obj_id in symmetric else "ADD", **_summary(by_obj[obj_id], symmetric),
               "failed_jobs": failed_per_obj.get(obj_id, 0)}
        rows.append({k: row[k] for k in _COLUMNS})
    total = {"obj_id": "ALL", "name": "ALL", "metric": "ADD(-S)", **_summary(list(scores), symmetric),
             "failed_jobs": len(failed_jobs)}
    return {"rows": rows, "all": {k: total[k] for k in _COLUMNS}, "failed_jobs": [dict(j) for j in failed_jobs],
            "symmetric_ids": sorted(symmetric)}


def _fmt(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.1f}"
    return str(value)


def table_markdown(table: Mapping, title: str = "") -> str:
    """The table as Markdown: one row per object and ``ALL``, then the failed jobs with their errors."""
    vsd = any(r["vsd_recall"] is not None for r in table["rows"])
    head = ["object", "instances", "ADD AUC", "ADD-S AUC", "sym. metric", "ADD(-S) AUC", "median rot. err. °"] \
        + (["VSD recall"] if vsd else []) + ["failed jobs"]
    lines = ([f"### {title}", ""] if title else []) + ["| " + " | ".join(head) + " |",
                                                        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for r in list(table["rows"]) + [table["all"]]:
        name = f"**{r['name']}**" if r["obj_id"] == "ALL" else f"{r['name']} ({r['obj_id']})"
        cells = [name, str(r["n"]), _fmt(r["add_auc"]), _fmt(r["adds_auc"]), r["metric"], _fmt(r["auc_sym"]),
                 _fmt(r["rot_err_median_deg"])]
        cells += [_fmt(r["vsd_recall"])] if vsd else []
        cells += [str(r["failed_jobs"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Symmetric ids (ADD-S in the ADD(-S) column): {table['symmetric_ids'] or 'none'}. AUC of the "
                 "accuracy–threshold curve up to 10 cm (YCB-Video toolbox), pooled over every scored instance.")
    if table["failed_jobs"]:
        lines += ["", "Failed jobs (their scored instances count as failures):", ""]
        lines += [f"- scene {j['scene_id']} object {j['obj_id']}: {j.get('error', 'did not finish')}"
                  for j in table["failed_jobs"]]
    return "\n".join(lines) + "\n"


def write_tables(table: Mapping, out_dir: str | Path, stem: str, title: str = "") -> dict[str, Path]:
    """``<stem>.md``, ``<stem>.csv`` (the rows and ``ALL``) and ``<stem>.json`` (everything) into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"md": write_text(out_dir / f"{stem}.md", table_markdown(table, title)),
             "json": write_json(out_dir / f"{stem}.json", json_safe(dict(table)))}
    with atomic_path(out_dir / f"{stem}.csv") as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(_COLUMNS))
        w.writeheader()
        for r in list(table["rows"]) + [table["all"]]:
            w.writerow({k: "" if r[k] is None else r[k] for k in _COLUMNS})
    paths["csv"] = out_dir / f"{stem}.csv"
    return paths


def plot_object_curves(scores: Sequence[Mapping], out_dir: str | Path, stem: str,
                       names: Mapping[int, str] | None = None) -> list[Path]:
    """Per-object accuracy–threshold curves, one figure for ADD and one for ADD-S (``<stem>_add.png``,
    ``<stem>_adds.png``), each curve labelled with its AUC."""
    from rbpf.viz import plot_auc_curves

    names = names or {}
    by_obj: dict[int, list] = defaultdict(list)
    for r in scores:
        by_obj[int(r["obj_id"])].append(r)
    paths = []
    for key, label in (("add", "ADD"), ("adds", "ADD-S")):
        curves = {names.get(o, f"obj_{o:06d}"): np.array([r[key] for r in rows], dtype=np.float64)
                  for o, rows in sorted(by_obj.items())}
        aucs = {name: auc_ycbv(d) for name, d in curves.items()}
        paths.append(plot_auc_curves(curves, Path(out_dir) / f"{stem}_{key}.png", label, aucs=aucs))
    return paths


