"""The ``boxes`` config group (conf/boxes: gt | bop_detections | csv | first), shared by trainers.track and
trainers.evaluate, and the detection readers behind it: hand-written files, hand-computed boxes."""

import json

import numpy as np
import pytest

from conftest import compose
from datamodules.detections import read_best_detections
from rbpf.tracking import DetectionBoxes, FirstFrameBox, StandInBoxes, jitter_box

OPTIONS = {"gt": "gt", "bop_detections": "bop_detections", "csv": "csv", "first": "first"}


def _detections(tmp_path):
    """The same three detections of object 2 in scene 5 (two in image 0, one in image 1, scores 0.9 / 0.4 / 0.6),
    plus one of another object and one of another scene, as a BOP JSON and as a dataset CSV."""
    rows = [(5, 0, 2, [10, 20, 50, 60], 0.9), (5, 0, 2, [100, 100, 140, 150], 0.4), (5, 1, 2, [12, 22, 52, 62], 0.6),
            (5, 1, 3, [0, 0, 30, 30], 1.0), (6, 1, 2, [0, 0, 30, 30], 1.0)]
    bop = [{"scene_id": s, "image_id": i, "category_id": o, "bbox": [b[0] + 0.5, b[1] + 0.5, b[2] - b[0], b[3] - b[1]],
            "score": sc, "time": 0.1} for s, i, o, b, sc in rows]  # COCO edges at integers: x0 = x - 0.5
    (tmp_path / "det.json").write_text(json.dumps(bop))
    lines = ["scene_id,im_id,obj_id,x0,y0,x1,y1,score"] + [f"{s},{i},{o},{','.join(map(str, b))},{sc}" for s, i, o, b, sc in rows]
    (tmp_path / "det.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "clip.csv").write_text("im_id,x0,y0,x1,y1,score\n0,10,20,50,60,0.9\n0,100,100,140,150,0.4\n"
                                       "1,12,22,52,62,0.6\n")
    return tmp_path


@pytest.mark.parametrize("name", list(OPTIONS))
def test_every_boxes_option_composes_for_tracking_with_every_key(name):
    cfg = compose("track", [f"boxes={name}"])
    assert cfg.boxes.source == OPTIONS[name]
    assert set(cfg.boxes) == {"source", "kind", "min_visib_fract", "centre_noise", "scale_noise", "seed", "file",
                              "min_score", "first"}
    assert cfg.boxes.seed == cfg.seed


def test_the_dataset_runner_adds_the_association_keys_and_refuses_one_video_boxes(tmp_path):
    from trainers.evaluate import EvaluateError, _validate

    cfg = compose("evaluate", ["boxes=csv"])
    assert (cfg.boxes.source, cfg.boxes.min_iou, cfg.boxes.max_age) == ("csv", 0.3, 10)
    with pytest.raises(EvaluateError, match=r"boxes=csv needs boxes.file=<detections file>$"):
        _validate(cfg)
    with pytest.raises(EvaluateError, match=r"boxes must be one of \['gt', 'bop_detections', 'csv'\].*'first'"):
        _validate(compose("evaluate", ["boxes=first", "boxes.first=[1,2,30,40]"]))


@pytest.mark.parametrize("overrides, match", [
    (["boxes=csv"], r"boxes=csv needs boxes.file=<detections file>"),
    (["boxes=bop_detections", "boxes.file=/nonexistent/det.json"], r"boxes.file: missing /nonexistent/det.json"),
    (["boxes=first"], r"boxes=first needs boxes.first=\[x0,y0,x1,y1\]"),
    (["boxes=gt", "boxes.min_score=high"], r"boxes.min_score must be a number or null"),
    (["boxes=gt", "boxes.centre_noise=-1"], r"boxes.centre_noise and boxes.scale_noise must be >= 0"),
    (["boxes=gt", "boxes.source=annotations"], r"boxes must be one of"),
])
def test_bad_boxes_settings_fail_before_tracking_in_one_line(overrides, match):
    from trainers.track import TrackError, validate

    with pytest.raises(TrackError, match=match) as e:
        validate(compose("track", overrides))
    assert "\n" not in str(e.value)


def test_track_builds_each_option_s_source_with_the_best_detection_above_min_score(tmp_path):
    from trainers.track import build_boxes

    root = _detections(tmp_path)
    assert isinstance(build_boxes(compose("track", ["boxes=gt"]), 5, 2), StandInBoxes)
    assert isinstance(build_boxes(compose("track", ["boxes=first", "boxes.first=[1,2,30,40]"]), 5, 2), FirstFrameBox)
    for name, file in (("bop_detections", "det.json"), ("csv", "det.csv"), ("csv", "clip.csv")):
        boxes = build_boxes(compose("track", [f"boxes={name}", f"boxes.file={root / file}", "boxes.min_score=0.5"]), 5, 2)
        assert isinstance(boxes, DetectionBoxes)
        assert sorted(boxes.boxes) == [0, 1], (name, file)
        np.testing.assert_allclose(boxes.boxes[0], [10, 20, 50, 60])  # 0.9 beats 0.4
        np.testing.assert_allclose(boxes.boxes[1], [12, 22, 52, 62])  # object 3 and scene 6 are not ours


def test_by_default_every_detection_counts_whatever_its_score(tmp_path):
    """boxes.min_score is null by default: a detector whose scores are logits (negative) still gives boxes."""
    from trainers.track import build_boxes

    (tmp_path / "logits.csv").write_text("im_id,x0,y0,x1,y1,score\n0,10,20,50,60,-2.5\n0,11,21,51,61,-3.0\n")
    cfg = compose("track", ["boxes=csv", f"boxes.file={tmp_path / 'logits.csv'}"])
    assert cfg.boxes.min_score is None
    np.testing.assert_allclose(build_boxes(cfg, 0, 1).boxes[0], [10, 20, 50, 60])  # -2.5 beats -3.0


def test_a_csv_saved_with_a_byte_order_mark_reads_as_its_columns(tmp_path):
    root = _detections(tmp_path)
    (root / "bom.csv").write_text((root / "det.csv").read_text(), encoding="utf-8-sig")
    assert (root / "bom.csv").read_bytes()[:3] == b"\xef\xbb\xbf"
    table = read_best_detections(root / "bom.csv", "csv", 5, 2)
    assert sorted(table) == [0, 1]  # the dataset CSV (scene 6 and object 3 left out), not read as one video
    np.testing.assert_allclose(table[1], [12, 22, 52, 62])


@pytest.mark.parametrize("file", ["det.json", "det.csv", "clip.csv"])
def test_min_score_drops_the_detections_below_it(tmp_path, file):
    root = _detections(tmp_path)
    kind = "bop_detections" if file.endswith(".json") else "csv"
    assert sorted(read_best_detections(root / file, kind, 5, 2, min_score=0.0)) == [0, 1]
    assert sorted(read_best_detections(root / file, kind, 5, 2, min_score=0.7)) == [0]  # 0.6 in image 1 dropped
    assert read_best_detections(root / file, kind, 5, 2, min_score=0.95) == {}


def test_jitter_box_moves_the_centre_by_shares_of_the_side_and_scales_the_size():
    box = np.array([10.0, 20.0, 50.0, 40.0])  # centre (30, 30), size (40, 20)
    np.testing.assert_allclose(jitter_box(box, [0.1, -0.5], 0.5), [4.0, 5.0, 64.0, 35.0])  # centre (34, 20), size (60, 30)
    np.testing.assert_allclose(jitter_box(box, [0.0, 0.0], -5.0), [26.0, 28.0, 34.0, 32.0])  # size at least 0.2×
    np.testing.assert_array_equal(jitter_box(box, [0.0, 0.0], 0.0), box)
