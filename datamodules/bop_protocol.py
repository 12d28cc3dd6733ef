"""The evaluation protocol of a BOP dataset split: which (scene, object) jobs a runner tracks, which frames are
scored, the candidate boxes of every image (annotated boxes or a detector's), and the dataset's results CSV in
the form bop_toolkit parses.

- Scored frames (:class:`ScoredFrames`): BOP's ``test_targets_bop19.json`` (a list of ``{scene_id, im_id,
  obj_id, inst_count}``), the YCB-Video toolbox keyframes (``image_sets/keyframe.txt``, lines
  ``<video:04d>/<frame:06d>``, 2,949 of them; the video number is the BOP ``scene_id``, the frame number its
  ``im_id``), or, when neither is given, every annotated frame. Every frame of a scene is tracked, in order;
  only the scored ones are evaluated and written to the dataset CSV.
- Jobs (:func:`split_jobs`): one per scene × object with at least one scored frame; ``n_instances`` is the
  largest number of instances of the object in one image of the scene (each instance is its own target).
- Results (:func:`write_dataset_csv`, :func:`check_bop_results_csv`): ``<method>_<dataset>-<split>.csv``,
  header ``scene_id,im_id,obj_id,score,R,t,time``, R row-major (9 values), t in millimetres (3 values), both
  space-separated, and one ``time`` per image: the sum of the step times of every target tracked in that image
  (``eval_bop19_pose`` rejects an image whose rows carry different times). bop_toolkit splits the file name at
  ``_`` and the dataset part at ``-``, so the method name carries no ``_`` and a split folder such as
  ``test_primesense`` is written ``test-primesense`` (:func:`bop_results_name`).

Convention: metres in memory, millimetres in the CSV; boxes ``(x0, y0, x1, y1)`` edge to edge (:mod:`rbpf.camera`).
"""

from __future__ import annotations

import csv
import logging
import re
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datamodules.bop import DatasetFormatError, json_field, load_json, require_file, scene_table
from rbpf.io import atomic_path

log = logging.getLogger(__name__)

__all__ = ["Job", "ScoredFrames", "read_test_targets", "read_keyframes", "split_jobs", "scene_instances",
           "bop_results_name", "parse_bop_results_name", "write_dataset_csv",
           "check_bop_results_csv", "BOP19_HEADER"]

BOP19_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


@dataclass(frozen=True)
class Job:
    """One scene × object of a split: every instance of ``obj_id`` in scene ``scene_id`` is tracked."""

    scene_id: int
    obj_id: int
    n_instances: int = 1

    @property
    def name(self) -> str:
        return f"scene_{self.scene_id:06d}_obj_{self.obj_id:06d}"


def read_test_targets(path: str | Path) -> dict[tuple[int, int], dict[int, int]]:
    """BOP ``test_targets_bop19.json`` → ``{(scene_id, im_id): {obj_id: inst_count}}``.

    Raises:
        FileNotFoundError / DatasetFormatError: one line, naming the file and the entry.
    """
    path = Path(path)
    raw = load_json(path, "BOP test targets: a list of {scene_id, im_id, obj_id, inst_count}")
    if not isinstance(raw, list):
        raise DatasetFormatError(f"{path}: expected a list of {{scene_id, im_id, obj_id, inst_count}}")
    targets: dict[tuple[int, int], dict[int, int]] = defaultdict(dict)
    for i, e in enumerate(raw):
        try:
            key = (int(e["scene_id"]), int(e["im_id"]))
            targets[key][int(e["obj_id"])] = int(e.get("inst_count", 1))
        except (KeyError, TypeError, ValueError):
            raise DatasetFormatError(f"{path}: entry {i} must have integer scene_id, im_id, obj_id[, inst_count]") \
                from None
    return dict(targets)


def read_keyframes(path: str | Path) -> set[tuple[int, int]]:
    """YCB-Video toolbox ``keyframe.txt`` (lines ``0048/000001``) → ``{(scene_id, im_id)}``.

    Raises:
        FileNotFoundError / DatasetFormatError: one line, naming the file and the line.
    """
    path = require_file(Path(path), "YCB-Video keyframes: lines <video:04d>/<frame:06d>")
    frames = set()
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        m = re.fullmatch(r"(?:.*/)?(\d+)/(\d+)", line)
        if m is None:
            raise DatasetFormatError(f"{path}: line {n} is {line!r}; expected <video>/<frame>, e.g. 0048/000001")
        frames.add((int(m.group(1)), int(m.group(2))))
    if not frames:
        raise DatasetFormatError(f"{path} lists no keyframes")
    return frames


class ScoredFrames:
    """Which (scene, image, object) the protocol scores: BOP targets, YCB-Video keyframes, or every annotated
    frame when neither is given.

    Args:
        targets: ``{(scene_id, im_id): {obj_id: inst_count}}`` (:func:`read_test_targets`) or None.
        keyframes: ``{(scene_id, im_id)}`` (:func:`read_keyframes`) or None; every annotated object of a
            keyframe is scored.
    """

    def __init__(self, targets: Mapping | None = None, keyframes: Iterable | None = None) -> None:
        if targets is not None and keyframes is not None:
            raise ValueError("protocol: give test targets or keyframes, not both")
        self.targets = None if targets is None else {tuple(k): dict(v) for k, v in targets.items()}
        self.keyframes = None if keyframes is None else {tuple(k) for k in keyframes}

    @classmethod
    def from_files(cls, targets: str | Path | None = None, keyframes: str | Path | None = None) -> "ScoredFrames":
        return cls(None if targets is None else read_test_targets(targets),
                   None if keyframes is None else read_keyframes(keyframes))

    @property
    def kind(self) -> str:
        return "test_targets" if self.targets is not None else "keyframes" if self.keyframes is not None \
            else "all annotated frames"

    def __call__(self, scene_id: int, im_id: int, obj_id: int) -> bool:
        key = (int(scene_id), int(im_id))
        if self.targets is not None:
            return int(obj_id) in self.targets.get(key, {})
        if self.keyframes is not None:
            return key in self.keyframes
        return True


def scene_instances(root: str | Path, split: str, scene_id: int) -> dict[int, list[tuple[int, int, float]]]:
    """Annotated instances of a scene per object: ``{obj_id: [(im_id, gt_index, visib_fract), ...]}`` in image
    order (``gt_index``: position in the image's ``scene_gt.json`` list)."""
    scene = Path(root) / split / f"{int(scene_id):06d}"
    gt_path, info_path = scene / "scene_gt.json", scene / "scene_gt_info.json"
    gt = scene_table(load_json(gt_path, "BOP scene_gt.json: {im_id: [{obj_id, cam_R_m2c, cam_t_m2c}, ...]}"),
                     gt_path, list)
    info = scene_table(load_json(info_path, "BOP scene_gt_info.json"), info_path, list) if info_path.is_file() else {}
    out: dict[int, list] = defaultdict(list)
    for im_id in sorted(gt, key=int):
        infos = info.get(im_id, [])
        for k, rec in enumerate(gt[im_id]):
            where = f"image {im_id} instance {k}"
            # an entry without visib_fract counts as visible; one that is no JSON object fails in json_field
            has_visib = k < len(infos) and (not isinstance(infos[k], dict) or "visib_fract" in infos[k])
            visib = float(json_field(infos[k], "visib_fract", info_path, where, 1)[0]) if has_visib else 1.0
            out[int(json_field(rec, "obj_id", gt_path, where, 1)[0])].append((int(im_id), k, visib))
    return dict(out)


def split_jobs(root: str | Path, split: str, scored: ScoredFrames | None = None, scene_ids=None,
               obj_ids=None) -> list[Job]:
    """The jobs of a split: every scene (or ``scene_ids``) × every object annotated in it (or ``obj_ids``) that
    the protocol scores in at least one frame, with the most instances of the object found in one image. An id
    of ``obj_ids`` that none of the scenes annotates is named in a warning (a typo, or an object absent from
    ``scene_ids``).

    Raises:
        FileNotFoundError / DatasetFormatError: a missing split folder or scene file (one line).
    """
    scored = scored or ScoredFrames()
    split_dir = Path(root) / split
    if not split_dir.is_dir():
        raise FileNotFoundError(f"missing {split_dir}: expected a BOP split folder of <scene_id:06d> scenes "
                                f"(tracking needs the full video split, e.g. ycbv_test_all.zip)")
    scenes = sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())
    if scene_ids is not None:
        wanted = {int(s) for s in scene_ids}
        missing = wanted - set(scenes)
        if missing:
            raise FileNotFoundError(f"scenes {sorted(missing)} are not in {split_dir}")
        scenes = [s for s in scenes if s in wanted]
    wanted_objects = None if obj_ids is None else {int(o) for o in obj_ids}
    jobs, annotated = [], set()
    for scene_id in scenes:
        for obj_id, instances in sorted(scene_instances(root, split, scene_id).items()):
            annotated.add(obj_id)
            if wanted_objects is not None and obj_id not in wanted_objects:
                continue
            if not any(scored(scene_id, im_id, obj_id) for im_id, _, _ in instances):
                continue
            per_image = defaultdict(int)
            for im_id, _, _ in instances:
                per_image[im_id] += 1
            jobs.append(Job(scene_id, obj_id, max(per_image.values())))
    if wanted_objects is not None and (missing := wanted_objects - annotated):  # a typo, or absent from these scenes
        log.warning("obj_ids %s are not annotated in scenes %s of %s (annotated: %s): no jobs for them",
                    sorted(missing), scenes, split_dir, sorted(annotated))
    return jobs


# -- results files --------------------------------------------------------------------------------------
def bop_results_name(method: str, dataset: str, split: str) -> str:
    """``<method>_<dataset>-<split>.csv`` as bop_toolkit parses it: no ``_`` in the method, the split folder's
    ``_`` as ``-`` (``test_primesense`` → ``test-primesense``: split ``test``, type ``primesense``)."""
    method = str(method).replace("_", "")
    if not method:
        raise ValueError("BOP results name: the method name is empty")
    if "-" in str(dataset) or "_" in str(dataset):
        raise ValueError(f"BOP results name: the dataset name {dataset!r} holds '_' or '-', which bop_toolkit "
                         "cannot parse (its folder name, e.g. ycbv, tless)")
    return f"{method}_{dataset}-{str(split).replace('_', '-')}.csv"


def parse_bop_results_name(path: str | Path) -> dict:
    """Method, dataset, split and split type of a results file name, as bop_toolkit's ``eval_bop19_pose`` reads
    it. Raises ValueError (one line) when the name does not parse."""
    stem = Path(path).stem
    parts = stem.split("_")
    if len(parts) != 2 or not parts[0] or "-" not in parts[1]:
        raise ValueError(f"{Path(path).name}: a BOP results file is named <method>_<dataset>-<split>.csv")
    dataset_info = parts[1].split("-")
    if not all(dataset_info) or len(dataset_info) > 3:
        raise ValueError(f"{Path(path).name}: the part after '_' must be <dataset>-<split>[-<split_type>]")
    return {"method": parts[0], "dataset": dataset_info[0], "split": dataset_info[1],
            "split_type": dataset_info[2] if len(dataset_info) > 2 else None}


def write_dataset_csv(path: str | Path, rows: Iterable[Mapping]) -> Path:
    """The dataset's BOP results CSV from estimate rows ``{scene_id, im_id, obj_id, score, R (3, 3), t (3,)
    metres, time}`` (``time``: the seconds of that target's step) plus, optionally, rows with ``R`` None (a
    target tracked in that image without an estimate: its time counts, it writes no row). Every row of an
    image gets the same ``time``, the sum over its targets. Rows are sorted by scene, image, object."""
    rows = list(rows)
    per_image = defaultdict(float)
    for r in rows:
        per_image[(int(r["scene_id"]), int(r["im_id"]))] += float(r["time"])
    estimates = sorted((r for r in rows if r.get("R") is not None),
                       key=lambda r: (int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]), -float(r["score"])))
    path = Path(path)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(BOP19_HEADER.split(","))
        for r in estimates:
            R = np.asarray(r["R"], dtype=np.float64).reshape(9)
            t = np.asarray(r["t"], dtype=np.float64).reshape(3) * 1000.0
            key = (int(r["scene_id"]), int(r["im_id"]))
            w.writerow([key[0], key[1], int(r["obj_id"]), f"{float(r['score']):.6f}",
                        " ".join(f"{v:.8f}" for v in R), " ".join(f"{v:.4f}" for v in t), f"{per_image[key]:.6f}"])
    return path


def check_bop_results_csv(path: str | Path) -> int:
    """Apply bop_toolkit's parsing rules (``inout.load_bop_results`` for ``bop19`` and the time check of
    ``eval_bop19_pose``) to a results file: its name, the exact header, 7 comma-separated fields per line,
    integer ids, a float score, 9 floats of R, 3 floats of t, a float time, and one time per image (within
    1 ms). Returns the number of estimates.

    Raises:
        ValueError: one line naming the file, the line and the broken rule.
    """
    path = Path(path)
    parse_bop_results_name(path)
    lines = path.read_text().splitlines()
    if not lines or lines[0] != BOP19_HEADER:
        raise ValueError(f"{path.name}: the first line must be {BOP19_HEADER!r}, got {lines[:1]}")
    times: dict[tuple[int, int], float] = {}
    for n, line in enumerate(lines[1:], start=2):
        elems = line.split(",")
        if len(elems) != 7:
            raise ValueError(f"{path.name}: line {n} has {len(elems)} fields, bop_toolkit expects 7")
        try:
            scene_id, im_id, obj_id = int(elems[0]), int(elems[1]), int(elems[2])
            float(elems[3])
            R = np.array(list(map(float, elems[4].split())), dtype=np.float64)
            t = np.array(list(map(float, elems[5].split())), dtype=np.float64)
            time_s = float(elems[6])
        except ValueError:
            raise ValueError(f"{path.name}: line {n} must hold int ids, a float score, R, t and time: {line!r}") \
                from None
        if R.size != 9 or t.size != 3:
            raise ValueError(f"{path.name}: line {n} needs 9 values of R and 3 of t, got {R.size} and {t.size}")
        key = (scene_id, im_id)
        if key in times and abs(times[key] - time_s) > 0.001:
            raise ValueError(f"{path.name}: line {n}: scene {scene_id} image {im_id} has times {times[key]} and "
                             f"{time_s}; eval_bop19_pose needs one time per image")
        times.setdefault(key, time_s)
        del obj_id
    return len(lines) - 1

