"""2D detections from files, as ``{im_id: (x0, y0, x1, y1)}`` for :class:`rbpf.tracking.DetectionBoxes`.

- CSV: header ``im_id,x0,y0,x1,y1[,score]`` (``frame`` is accepted for ``im_id``), boxes edge to edge in this
  project's pixel convention; frames without a row have no detection. Several rows of one frame: the highest
  score wins; rows below ``min_score`` are skipped.
- Dataset CSV (``trainers.evaluate``, every scene and object in one file): header
  ``scene_id,im_id,obj_id,x0,y0,x1,y1[,score]``, boxes as in the CSV above; every row is kept (several instances,
  false positives), filtered by scene, object and score.
- BOP detections JSON (the BOP challenge's default detections): a list of ``{scene_id, image_id, category_id,
  bbox: [x, y, w, h], score}``, COCO boxes (top-left corner, pixel edges at integers), filtered by scene and
  object; the highest score per image wins.

Scores and box coordinates must be finite numbers: a NaN, an infinity or a word is refused naming the file, its
line (CSV) or entry (JSON) and the field — a NaN score would otherwise drop its row silently.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["read_detections_csv", "read_detections_csv_all", "read_bop_detections", "read_bop_detections_all",
           "read_best_detections"]


def _number(value, where: str, field: str) -> float:
    """``value`` of ``field`` as a finite float, or a one-line ValueError naming ``where`` (the file and its line
    or entry) and the field."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number):
        raise ValueError(f"{where}: {field} {value!r} must be a finite number")
    return number


def _csv_row(row: dict, where: str, ids: tuple[str, ...]) -> tuple[tuple[int, ...], np.ndarray, float]:
    """The integer ``ids`` columns, the box and the score (1.0 when absent or empty) of a detections CSV row,
    checked; one-line ValueErrors naming ``where`` (the file and line) and the column.

    Returns:
        ``(ids, box, score)``, the box ``(x0, y0, x1, y1)`` float64 with x1 > x0 and y1 > y0.
    """
    values = []
    for key in ids:
        try:
            values.append(int(row.get(key)))
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {key} {row.get(key)!r} must be an integer") from None
    box = np.array([_number(row.get(k), where, k) for k in ("x0", "y0", "x1", "y1")])
    score = _number(row.get("score") or 1.0, where, "score")
    if box[2] <= box[0] or box[3] <= box[1]:
        raise ValueError(f"{where}: box {box.tolist()} needs x1 > x0 and y1 > y0")
    return tuple(values), box, score


def _keep_best(table: dict, im_id: int, box: np.ndarray, score: float) -> None:
    if im_id not in table or score > table[im_id][1]:
        table[im_id] = (box, score)


def read_detections_csv(path: str | Path, min_score: float = 0.0) -> dict[int, np.ndarray]:
    """Boxes per image id from a detections CSV (see the module docstring), each image's best scoring at least
    ``min_score``.

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file, the row and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing {path}: expected a detections CSV with columns im_id,x0,y0,x1,y1[,score]")
    table: dict = {}
    with path.open(newline="", encoding="utf-8-sig") as f:
        reader = csv.DictReader(f)
        fields = set(reader.fieldnames or [])
        key = "im_id" if "im_id" in fields else "frame"
        missing = {key, "x0", "y0", "x1", "y1"} - fields
        if missing:
            raise ValueError(f"{path}: missing columns {sorted(missing)}; expected im_id,x0,y0,x1,y1[,score]")
        for line, row in enumerate(reader, start=2):
            (im_id,), box, score = _csv_row(row, f"{path}: line {line}", (key,))
            if score >= float(min_score):
                _keep_best(table, im_id, box, score)
    return {k: v[0] for k, v in table.items()}


_DATASET_CSV = ("scene_id", "im_id", "obj_id", "x0", "y0", "x1", "y1")


def read_detections_csv_all(path: str | Path, scene_id: int, obj_id: int,
                            min_score: float = 0.0) -> dict[int, list[tuple[np.ndarray, float]]]:
    """Every detection of one object in one scene from a dataset CSV (see the module docstring) with a score of
    at least ``min_score``, per image id, best first: ``{im_id: [(box, score), ...]}``.

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file, the line and what was expected.
    """
    path = Path(path)
    expected = ",".join(_DATASET_CSV) + "[,score]"
    if not path.is_file():
        raise FileNotFoundError(f"missing {path}: expected a detections CSV with columns {expected}")
    table: dict = {}
    with path.open(newline="", encoding="utf-8-sig") as f:
        reader = csv.DictReader(f)
        missing = set(_DATASET_CSV) - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: missing columns {sorted(missing)}; expected {expected}")
        for line, row in enumerate(reader, start=2):
            (scene, im_id, obj), box, score = _csv_row(row, f"{path}: line {line}", ("scene_id", "im_id", "obj_id"))
            if scene == int(scene_id) and obj == int(obj_id) and score >= float(min_score):
                table.setdefault(im_id, []).append((box, score))
    return {k: sorted(v, key=lambda bs: -bs[1]) for k, v in table.items()}


def read_bop_detections(path: str | Path, scene_id: int, obj_id: int, min_score: float = 0.0) -> dict[int, np.ndarray]:
    """Boxes per image id of one object in one scene from a BOP detections JSON (the best-scoring one per image,
    at least ``min_score``).

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file.
    """
    table = read_bop_detections_all(path, scene_id, obj_id, min_score)
    return {k: v[0][0] for k, v in table.items()}


def read_best_detections(path: str | Path, kind: str, scene_id: int, obj_id: int,
                         min_score: float = 0.0) -> dict[int, np.ndarray]:
    """The best detection per image id of one object in one scene, scoring at least ``min_score``, from a file of
    ``kind`` ``"bop_detections"`` (JSON) or ``"csv"`` — a one-video CSV, or a dataset CSV (the header has
    ``scene_id`` and ``obj_id``) filtered by scene and object.

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file.
    """
    if kind == "bop_detections":
        return read_bop_detections(path, scene_id, obj_id, min_score)
    if kind != "csv":
        raise ValueError(f"detections kind must be 'bop_detections' or 'csv', got {kind!r}")
    path = Path(path)
    if path.is_file():
        with path.open(newline="", encoding="utf-8-sig") as f:
            header = set(next(csv.reader(f), []))
        if {"scene_id", "obj_id"} <= header:
            return {k: v[0][0] for k, v in read_detections_csv_all(path, scene_id, obj_id, min_score).items()}
    return read_detections_csv(path, min_score)


def read_bop_detections_all(path: str | Path, scene_id: int, obj_id: int,
                            min_score: float = 0.0) -> dict[int, list[tuple[np.ndarray, float]]]:
    """Every detection of one object in one scene with a score of at least ``min_score``, per image id, best
    first: ``{im_id: [(box, score), ...]}`` (several instances of one object, false positives included).

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file (and a bad entry's index and field).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing {path}: expected a BOP detections JSON")
    try:
        entries = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected a list of {{scene_id, image_id, category_id, bbox, score}}")
    table: dict = {}
    for i, e in enumerate(entries):
        try:
            if not isinstance(e, dict):
                raise TypeError
            if int(e["scene_id"]) != int(scene_id) or int(e["category_id"]) != int(obj_id):
                continue
            bbox, im_id = e["bbox"], int(e["image_id"])
            if not isinstance(bbox, list) or len(bbox) != 4:
                raise TypeError
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{path}: entry {i} must have scene_id, image_id, category_id, bbox [x, y, w, h]") from None
        x, y, w, h = (_number(v, f"{path}: entry {i}", f"bbox {k}") for k, v in zip("xywh", bbox))
        score = _number(e.get("score", 1.0), f"{path}: entry {i}", "score")
        if w > 0 and h > 0 and score >= float(min_score):  # COCO edges at integers → pixel centres at integers
            table.setdefault(im_id, []).append((np.array([x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5]), score))
    return {k: sorted(v, key=lambda bs: -bs[1]) for k, v in table.items()}
