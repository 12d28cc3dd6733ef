"""trainers.evaluate on a generated BOP dataset: 3 scenes × 2 objects (a textured asymmetric toy and a
rotationally symmetric cylinder; scene 2 holds two cylinders), a T-LESS-like ``models_cad`` folder the encoders
the codebooks are rendered from, and a detections JSON with misses and false positives. Untrained smoke-size
encoders with 45° codebooks: the tests check the protocol, files and tables, not accuracy."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest

from conftest import compose
from datamodules.bop_protocol import (ScoredFrames, bop_results_name, check_bop_results_csv, parse_bop_results_name,
                                      read_keyframes, read_test_targets, split_jobs)
from rbpf.evaluation import match_below_threshold, match_instances
from rbpf.tables import object_table, table_markdown, write_tables
from rbpf.tracking import associate_boxes, box_iou

N_FRAMES = 6
#: scene id → the dataset object id of each rendered object (2 = the cylinder; scene 2 has two of them)
SCENES = {1: (1, 2), 2: (1, 2, 2), 3: (2, 1)}


def make_dataset(root):
    """Render the dataset (160×120, 6 frames a scene) and copy ``models`` to ``models_cad``, the cylinder
    recoloured there (the tracker must take ``models_cad``, the scores ``models``)."""
    import trimesh

    from datamodules.synthetic import SequenceConfig, generate_sequence
    from rbpf.objects import ObjectModel, Symmetry, default_object
    from rbpf.render import Renderer

    cyl = trimesh.creation.cylinder(radius=0.03, height=0.09, sections=48)
    cyl.visual.vertex_colors = np.tile([200, 80, 40, 255], (len(cyl.vertices), 1))
    cylinder = ObjectModel.from_mesh(cyl, "cylinder", textured=False,
                                     symmetry=Symmetry("continuous", np.eye(4)[None], np.array([0, 0, 1.0]), np.zeros(3)))
    models = {1: default_object(), 2: cylinder}
    settings = dict(n_frames=N_FRAMES, width=160, height=120, fx=150.0, fy=150.0, n_occluders=0, full_occlusion=(),
                    z_min=0.4, z_max=0.7)
    renderer = Renderer(160, 120)
    try:
        for scene_id, ids in SCENES.items():
            generate_sequence(root, [models[i] for i in ids], SequenceConfig(**settings, seed=scene_id),
                              renderer=renderer, scene_id=scene_id, obj_ids=ids)
    finally:
        renderer.close()
    shutil.copytree(root / "models", root / "models_cad")
    # the CAD cylinder another colour: a tracker built from `models` would not match its codebook (key check)
    cad = trimesh.load(root / "models_cad" / "obj_000002.ply", process=False)
    cad.visual.vertex_colors = np.tile([90, 160, 200, 255], (len(cad.vertices), 1))
    cad.export(root / "models_cad" / "obj_000002.ply")
    return root


#: The false positive of every image (object 1, COCO x, y, w, h): a small box in a corner, scored 0.6.
FALSE_POSITIVE = [2, 2, 12, 10]


def make_detections(root, path, csv_path):
    """BOP detections from the annotated amodal boxes (COCO x, y, w, h, score 0.8), every third one missing
    after the first image, plus :data:`FALSE_POSITIVE` in every image; the same detections as a dataset CSV
    (``scene_id,im_id,obj_id,x0,y0,x1,y1,score``, pixel edges). Returns the missed (scene, image, object,
    instance)."""
    entries, dropped = [], []
    for scene_id in SCENES:
        scene = root / "test" / f"{scene_id:06d}"
        gt = json.loads((scene / "scene_gt.json").read_text())
        info = json.loads((scene / "scene_gt_info.json").read_text())
        n = 0
        for im_id in sorted(gt, key=int):
            for g, (rec, inf) in enumerate(zip(gt[im_id], info[im_id])):
                x, y, w, h = inf["bbox_obj"]
                n += 1
                if n % 3 == 0 and int(im_id) > 0:
                    dropped.append((scene_id, int(im_id), rec["obj_id"], g))
                    continue
                entries.append({"scene_id": scene_id, "image_id": int(im_id), "category_id": rec["obj_id"],
                                "bbox": [x, y, w + 1, h + 1], "score": 0.8, "time": 0.1})
            entries.append({"scene_id": scene_id, "image_id": int(im_id), "category_id": 1, "bbox": FALSE_POSITIVE,
                            "score": 0.6, "time": 0.1})
    path.write_text(json.dumps(entries))
    lines = ["scene_id,im_id,obj_id,x0,y0,x1,y1,score"]
    for e in entries:  # COCO edges at integers → this project's pixel edges at half-integers
        x, y, w, h = e["bbox"]
        lines.append(f"{e['scene_id']},{e['image_id']},{e['category_id']},{x - 0.5},{y - 0.5},{x + w - 0.5},"
                     f"{y + h - 0.5},{e['score']}")
    csv_path.write_text("\n".join(lines) + "\n")
    return dropped


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """The dataset, its detections and, per object, a seeded untrained encoder of the smoke network with its
    real codebook (45° grid, rendered from models_cad), where trainers.train would put them: the runner's
    protocol, files and tables do not depend on how well the encoder was trained."""
    import torch

    from rbpf.autoencoder import AutoEncoder, save_autoencoder
    from trainers.codebook import build_and_save
    from trainers.jobs import build_object
    from trainers.train import build_view

    root = make_dataset(tmp_path_factory.mktemp("bop") / "synth")
    out = tmp_path_factory.mktemp("out")
    dropped = make_detections(root, root / "detections.json", root / "detections.csv")
    for obj_id in (1, 2):
        cfg = compose("train", ["preset=smoke", "object=bop", f"object.bop_root={root}", "object.models=models_cad",
                                f"object.obj_id={obj_id}", f"object.name=synth_obj_{obj_id}", f"paths.outputs={out}",
                                "codebook.grid_step_deg=45"])
        obj = build_object(cfg.object)
        torch.manual_seed(obj_id)
        m = cfg.model
        encoder = AutoEncoder(int(m.input_size), list(m.channels), int(m.code_dim), norm=m.norm).eval()
        save_autoencoder(encoder, f"{cfg.paths.models}/encoder.pt", {"object": obj.name, "global_step": 0})
        _, pr = build_and_save(cfg, obj, build_view(cfg, obj), encoder, rebuild=True)
        pr.renderer.close()
    return {"root": root, "out": out, "dropped": dropped}


def run(bench, name, *overrides, variant="rgbd", models="models_cad"):
    from trainers.evaluate import evaluate

    cfg = compose("evaluate", ["preset=smoke", f"filter={variant}", f"dataset.root={bench['root']}", "dataset.name=synth",
                               f"object.models={models}", f"paths.outputs={bench['out']}", "progress=false",
                               f"output.dir={bench['out'] / name}", *overrides])
    run_dir = bench["out"] / name / "run"
    run_dir.mkdir(parents=True, exist_ok=True)
    return cfg, evaluate(cfg, run_dir)


@pytest.fixture(scope="module")
def full_run(bench):
    return run(bench, "full", "evaluation.vsd=true")


def _tracks(path):
    import csv

    with path.open() as f:
        return list(csv.DictReader(f))


# -- the runner ------------------------------------------------------------------------------------------
def test_every_scene_and_instance_is_a_job_and_the_csv_passes_bop_toolkit_rules(bench, full_run):
    cfg, result = full_run
    out = bench["out"] / "full"
    assert result["n_jobs"] == 6 and result["n_failed"] == 0 and set(result["jobs"].values()) == {"complete"}
    csv_path = out / "rbpf-rgbd_synth-test.csv"
    assert result["csv"] == str(csv_path)
    assert parse_bop_results_name(csv_path) == {"method": "rbpf-rgbd", "dataset": "synth", "split": "test",
                                                "split_type": None}
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    assert check_bop_results_csv(csv_path) == len(lines) - 1 == result["n_estimates"]
    # one time per image: the sum of the step times of every target of every object in that image
    tracks = [r for p in sorted((out / "jobs").glob("*/tracks.csv")) for r in _tracks(p)]
    assert len(tracks) == N_FRAMES * sum(len(ids) for ids in SCENES.values())  # every frame of every target
    expected = {}
    for r in tracks:
        key = (int(r["scene_id"]), int(r["im_id"]))
        expected[key] = expected.get(key, 0.0) + float(r["time"])
    for line in lines[1:]:
        f = line.split(",")
        assert float(f[6]) == pytest.approx(expected[(int(f[0]), int(f[1]))], abs=2e-6)
        assert len(f[4].split()) == 9 and len(f[5].split()) == 3
        R = np.array(f[4].split(), dtype=float).reshape(3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        t_mm = np.array(f[5].split(), dtype=float)  # millimetres: the job's estimate (metres) × 1000
        assert any(np.allclose(t_mm, 1000 * np.array(r["t"].split(), dtype=float), atol=1e-3) for r in tracks
                   if (r["scene_id"], r["im_id"], r["obj_id"]) == (f[0], f[1], f[2]) and r["t"])
    assert (out / "tables.md").is_file() and (out / "tables.csv").is_file() and (out / "tables_add.png").is_file()


def test_two_instances_of_one_object_are_separate_targets(bench, full_run):
    job = bench["out"] / "full" / "jobs" / "scene_000002_obj_000002"
    targets = {r["target"] for r in _tracks(job / "tracks.csv")}
    assert targets == {"0", "1"}
    scores = json.loads((job / "scores.json").read_text())
    assert len(scores) == 2 * N_FRAMES
    for im_id in range(N_FRAMES):
        rows = [s for s in scores if s["im_id"] == im_id]
        assert sorted(s["instance"] for s in rows) == [0, 1]
        matched = [s["target"] for s in rows if s["target"] is not None]
        assert len(matched) == len(set(matched))  # one target scores one instance
    assert len(split_jobs(bench["root"], "test")) == 6
    assert {(j.scene_id, j.obj_id): j.n_instances for j in split_jobs(bench["root"], "test")}[(2, 2)] == 2


def test_object_ids_no_scene_annotates_are_named_not_silently_dropped(bench, caplog):
    with caplog.at_level(logging.WARNING, logger="datamodules.bop_protocol"):  # a typo such as 30 for 3
        assert {j.obj_id for j in split_jobs(bench["root"], "test", obj_ids=[1, 30])} == {1}
    assert "obj_ids [30] are not annotated in scenes" in caplog.text and "(annotated: [1, 2])" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="datamodules.bop_protocol"):
        split_jobs(bench["root"], "test", obj_ids=[1, 2])
    assert "not annotated" not in caplog.text


def test_the_table_is_the_pooled_auc_of_the_jobs_scores(bench, full_run):
    from rbpf.metrics import auc_ycbv, tless_vsd_recall

    out = bench["out"] / "full"
    table = json.loads((out / "tables.json").read_text())
    scores = [s for p in (out / "jobs").glob("*/scores.json") for s in json.loads(p.read_text())]
    inf = float("inf")
    for row in table["rows"]:
        mine = [s for s in scores if s["obj_id"] == row["obj_id"]]
        add = [inf if s["add"] is None else s["add"] for s in mine]
        adds = [inf if s["adds"] is None else s["adds"] for s in mine]
        assert row["n"] == len(mine) == N_FRAMES * sum(ids.count(row["obj_id"]) for ids in SCENES.values())
        assert row["add_auc"] == pytest.approx(auc_ycbv(add)) and row["adds_auc"] == pytest.approx(auc_ycbv(adds))
        assert row["auc_sym"] == pytest.approx(auc_ycbv(adds if row["obj_id"] == 2 else add))
        rot = [inf if s["rot_err_deg"] is None else s["rot_err_deg"] for s in mine]
        assert row["rot_err_median_deg"] == pytest.approx(float(np.median(rot)))
        assert row["vsd_recall"] == pytest.approx(100 * tless_vsd_recall([s["vsd"] for s in mine],
                                                                          [s["visib_fract"] for s in mine]))
    assert table["symmetric_ids"] == [2]  # from models_info.json (the cylinder's continuous symmetry)
    assert table["all"]["n"] == len(scores)


def test_the_tracker_takes_the_training_models_and_refuses_others(bench):
    """The encoders were trained on ``models_cad`` (its cylinder recoloured): tracking with ``models`` is another
    mesh than the codebook's, and the job fails with the provenance error instead of tracking."""
    _, result = run(bench, "wrong_models", "dataset.scene_ids=[1]", "dataset.obj_ids=[2]", variant="single_frame",
                    models="models")
    assert result["n_failed"] == 1
    table = json.loads((bench["out"] / "wrong_models" / "tables.json").read_text())
    assert "codebook.pt does not belong to" in table["failed_jobs"][0]["error"]


def test_keyframes_score_only_the_named_frames(bench):
    keyframes = bench["root"] / "keyframe.txt"
    keyframes.write_text("0001/000002\n0003/000004\n0003/000005\n")
    cfg, result = run(bench, "keyframes", f"protocol.keyframes={keyframes}", variant="single_frame")
    out = bench["out"] / "keyframes"
    assert result["n_jobs"] == 4 and result["protocol"] == "keyframes"  # scene 2 has no keyframe: no job
    scores = [s for p in (out / "jobs").glob("*/scores.json") for s in json.loads(p.read_text())]
    assert {(s["scene_id"], s["im_id"]) for s in scores} == {(1, 2), (3, 4), (3, 5)}
    assert len(scores) == 6  # two objects in each keyframe
    csv_path = out / bop_results_name("rbpf-single_frame", "synth", "test")
    assert csv_path.name == "rbpf-singleframe_synth-test.csv"
    rows = csv_path.read_text().splitlines()[1:]
    assert {(int(r.split(",")[0]), int(r.split(",")[1])) for r in rows} <= {(1, 2), (3, 4), (3, 5)}
    # every frame is still tracked, in order
    tracks = _tracks(out / "jobs" / "scene_000003_obj_000001" / "tracks.csv")
    assert [int(r["im_id"]) for r in tracks] == list(range(N_FRAMES))
    assert [r["scored"] for r in tracks] == ["0", "0", "0", "0", "1", "1"]


def _true_boxes(root, scene_id, obj_id):
    """``{im_id: [(gt index, (x0, y0, x1, y1)), ...]}``: the annotated amodal boxes of one object, and K."""
    scene = root / "test" / f"{scene_id:06d}"
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    K = np.array(json.loads((scene / "scene_camera.json").read_text())["0"]["cam_K"]).reshape(3, 3)
    boxes = {int(i): [(g, np.array([x, y, x + w, y + h], float)) for g, (rec, (x, y, w, h)) in
                      enumerate(zip(gt[i], (inf["bbox_obj"] for inf in info[i]))) if rec["obj_id"] == obj_id]
             for i in gt}
    return boxes, K


def test_detections_with_misses_and_false_positives(bench):
    """Single-frame estimates from the detections: one per detected instance, at its true box, none where
    the detector missed the instance, never on the false positive (it scores below the true boxes and lies
    far from every track); a score threshold above every detection leaves no estimate at all; the same
    detections as a dataset CSV give the same tracks."""
    root = bench["root"]
    cfg, result = run(bench, "detections", "boxes=bop_detections", f"boxes.file={root / 'detections.json'}",
                      variant="single_frame")
    assert result["n_failed"] == 0 and result["n_jobs"] == 6
    check_bop_results_csv(result["csv"])
    dropped = {(s, i, o): g for s, i, o, g in bench["dropped"]}
    assert len(dropped) >= 4
    n_checked = 0
    for (scene_id, obj_id) in {(s, o) for s, ids in SCENES.items() for o in ids}:
        true, K = _true_boxes(root, scene_id, obj_id)
        rows = _tracks(bench["out"] / "detections" / "jobs" / f"scene_{scene_id:06d}_obj_{obj_id:06d}"
                       / "tracks.csv")
        for im_id, instances in true.items():
            estimates = [np.array(r["t"].split(), float) for r in rows if int(r["im_id"]) == im_id and r["t"]]
            missed = sum((scene_id, im_id, obj_id) in dropped and dropped[(scene_id, im_id, obj_id)] == g
                         for g, _ in instances)
            assert len(estimates) == len(instances) - missed, (scene_id, obj_id, im_id)
            for t in estimates:  # the estimate's origin projects into one of the instance's true boxes
                u, v = (K @ t)[:2] / t[2]
                assert any(b[0] <= u <= b[2] and b[1] <= v <= b[3] for _, b in instances), (scene_id, im_id, u, v)
                assert not (u < 20 and v < 20)  # not the false positive in the corner
                n_checked += 1
    assert n_checked == N_FRAMES * sum(len(ids) for ids in SCENES.values()) - len(dropped)  # every detected instance
    # detections below boxes.min_score are ignored: none left, no estimate, every scored instance a failure
    _, none = run(bench, "detections_threshold", "boxes=bop_detections", f"boxes.file={root / 'detections.json'}",
                  "boxes.min_score=0.9", variant="single_frame")
    assert none["n_failed"] == 0 and none["all"]["add_auc"] == 0.0
    assert all(not r["t"] for p in (bench["out"] / "detections_threshold" / "jobs").glob("*/tracks.csv")
               for r in _tracks(p))
    # the dataset CSV of the same detections: the same tracks
    run(bench, "detections_csv", "boxes=csv", f"boxes.file={root / 'detections.csv'}", variant="single_frame")
    for p in (bench["out"] / "detections" / "jobs").glob("*/tracks.csv"):
        other = bench["out"] / "detections_csv" / "jobs" / p.parent.name / "tracks.csv"
        strip = lambda rows: [(r["im_id"], r["target"], r["R"], r["t"]) for r in rows]
        assert strip(_tracks(p)) == strip(_tracks(other)), p.parent.name


def test_dataset_detections_csv_reader_keeps_every_row_and_names_bad_lines(tmp_path):
    from datamodules.detections import read_detections_csv_all

    path = tmp_path / "d.csv"
    path.write_text("scene_id,im_id,obj_id,x0,y0,x1,y1,score\n1,0,2,0,0,10,10,0.5\n1,0,2,5,5,20,20,0.9\n"
                    "1,1,2,0,0,4,4,0.2\n2,0,2,0,0,9,9,0.9\n1,0,3,0,0,9,9,0.9\n")
    got = read_detections_csv_all(path, 1, 2)
    assert sorted(got) == [0, 1] and [s for _, s in got[0]] == [0.9, 0.5]  # best first, other scenes/objects out
    assert got[0][0][0].tolist() == [5, 5, 20, 20]
    assert sorted(read_detections_csv_all(path, 1, 2, min_score=0.3)) == [0]
    path.write_text("scene_id,im_id,x0,y0,x1,y1\n1,0,0,0,1,1\n")
    with pytest.raises(ValueError, match=r"d.csv: missing columns \['obj_id'\]"):
        read_detections_csv_all(path, 1, 2)
    path.write_text("scene_id,im_id,obj_id,x0,y0,x1,y1\n1,0,2,5,0,1,1\n")
    with pytest.raises(ValueError, match="d.csv: line 2: box"):
        read_detections_csv_all(path, 1, 2)


def test_a_restarted_run_skips_finished_jobs_and_lists_failed_ones(bench):
    models = bench["out"] / "models" / "synth_obj_2" / "smoke"
    hidden = models.parent / "hidden"
    shutil.move(models, hidden)
    try:
        cfg, first = run(bench, "restart", variant="single_frame")
    finally:
        shutil.move(hidden, models)
    out = bench["out"] / "restart"
    assert first["n_failed"] == 3 and sorted(first["jobs"].values()).count("complete") == 3
    table = json.loads((out / "tables.json").read_text())
    assert [(j["scene_id"], j["obj_id"]) for j in table["failed_jobs"]] == [(1, 2), (2, 2), (3, 2)]
    assert all(j["error"].startswith("TrackError: missing") and "encoder.pt" in j["error"] for j in table["failed_jobs"])
    row2 = next(r for r in table["rows"] if r["obj_id"] == 2)
    assert row2["failed_jobs"] == 3 and row2["n"] == 4 * N_FRAMES and row2["add_auc"] == 0.0  # failures, not dropped
    assert "Failed jobs" in (out / "tables.md").read_text()
    done = out / "jobs" / "scene_000001_obj_000001"
    stamp = ((done / "run.json").stat().st_mtime_ns, (done / "tracks.csv").read_text())

    cfg, second = run(bench, "restart", variant="single_frame")
    assert second["jobs"] == {"scene_000001_obj_000001": "skipped", "scene_000001_obj_000002": "complete",
                              "scene_000002_obj_000001": "skipped", "scene_000002_obj_000002": "complete",
                              "scene_000003_obj_000001": "skipped", "scene_000003_obj_000002": "complete"}
    assert ((done / "run.json").stat().st_mtime_ns, (done / "tracks.csv").read_text()) == stamp
    assert second["n_failed"] == 0 and json.loads((out / "tables.json").read_text())["failed_jobs"] == []
    # another filter setting is another config: the job is not taken as finished
    cfg, third = run(bench, "restart", "filter.similarity_sigma=0.07", "dataset.scene_ids=[1]", "dataset.obj_ids=[1]",
                     variant="single_frame")
    assert third["jobs"] == {"scene_000001_obj_000001": "complete"}


# -- the parts, against hand-computed values ---------------------------------------------------------------
def test_object_table_equals_hand_computed_aucs(tmp_path):
    inf = float("inf")
    rows = [dict(obj_id=1, add=a, adds=s, vsd=v, visib_fract=f, rot_err_deg=r) for a, s, v, f, r in
            [(0.02, 0.01, 0.1, 1.0, 5.0), (0.06, 0.03, 0.5, 1.0, 10.0), (inf, 0.05, 1.0, 1.0, 20.0),
             (inf, inf, 0.2, 0.05, inf)]]
    rows += [dict(obj_id=2, add=a, adds=s, vsd=v, visib_fract=0.5, rot_err_deg=r)
             for a, s, v, r in [(0.08, 0.025, 0.29, 3.0), (inf, 0.04, 0.31, 7.0)]]
    t = object_table(rows, symmetric_ids=[2], names={1: "toy", 2: "cyl"},
                     failed_jobs=[{"scene_id": 3, "obj_id": 2, "error": "RuntimeError: boom"}])
    r1, r2 = t["rows"]
    # obj 1, ADD: curve steps 1/4 at 2 cm, 2/4 at 6 cm → (0.02·0.25 + 0.04·0.5 + 0.04·0.5) / 0.1 = 45 %
    assert (r1["add_auc"], r1["adds_auc"], r1["auc_sym"], r1["metric"]) == pytest.approx((45.0, 65.0, 45.0, "ADD"))
    # obj 2, ADD: 0.5 from 8 cm → 50 %; ADD-S: 0.5 at 2.5 cm, 1 at 4 cm → (0.0125 + 0.015 + 0.06) / 0.1 = 87.5 %
    assert (r2["add_auc"], r2["adds_auc"], r2["auc_sym"], r2["metric"]) == pytest.approx((50.0, 87.5, 87.5, "ADD-S"))
    a = t["all"]
    # pooled over all six instances: ADD 0.22/6, ADD-S 0.395/6, ADD(-S) (obj 1 ADD + obj 2 ADD-S) 0.315/6 (/ 0.1)
    assert (a["add_auc"], a["adds_auc"], a["auc_sym"]) == pytest.approx((220 / 6, 395 / 6, 315 / 6))
    # VSD recall: obj 1 one of three visible instances below 0.3, obj 2 one of two, all 2 of 5
    assert (r1["vsd_recall"], r2["vsd_recall"], a["vsd_recall"]) == pytest.approx((100 / 3, 50.0, 40.0))
    assert (r1["failed_jobs"], r2["failed_jobs"], a["failed_jobs"], a["n"]) == (0, 1, 1, 6)
    # median rotation error, a missing estimate counted as inf: (10 + 20) / 2, (3 + 7) / 2, all six: (7 + 10) / 2
    assert (r1["rot_err_median_deg"], r2["rot_err_median_deg"], a["rot_err_median_deg"]) == pytest.approx((15.0, 5.0, 8.5))
    # scores written before the rotation error existed: unknown, not a failure
    old = object_table([{k: v for k, v in r.items() if k != "rot_err_deg"} for r in rows])
    assert old["all"]["rot_err_median_deg"] is None and old["all"]["add_auc"] == pytest.approx(a["add_auc"])
    md = table_markdown(t, "hand")
    assert "| cyl (2) | 2 | 50.0 | 87.5 | ADD-S | 87.5 | 5.0 | 50.0 | 1 |" in md
    assert "scene 3 object 2: RuntimeError: boom" in md
    paths = write_tables(t, tmp_path, "t")
    assert paths["csv"].read_text().splitlines()[0] == "obj_id,name,n,add_auc,adds_auc,metric,auc_sym,rot_err_median_deg,vsd_recall,failed_jobs"
    assert json.loads(paths["json"].read_text())["all"]["n"] == 6


def test_box_association_keeps_instances_apart_and_ignores_far_false_positives():
    a = lambda x: np.array([x, 10.0, x + 20, 30.0])
    fp = (np.array([100.0, 80, 110, 90]), 0.99)
    candidates = {0: [(a(0), 0.9), (a(50), 0.8)],
                  1: [fp, (a(52), 0.7), (a(2), 0.6)],   # both instances moved, a false positive scores highest
                  2: [(a(4), 0.9)],                      # instance 2 missed
                  3: [fp, (a(6), 0.9), (a(56), 0.9)]}
    tracks = associate_boxes(candidates, [0, 1, 2, 3], n_targets=2, max_age=5)
    assert sorted(tracks[0]) == [0, 1, 2, 3] and [b[0] for b in tracks[0].values()] == [0, 2, 4, 6]
    assert sorted(tracks[1]) == [0, 1, 3] and [b[0] for b in tracks[1].values()] == [50, 52, 56]
    one = associate_boxes({0: [fp, (a(0), 0.5)], 1: [(a(1), 0.5)]}, [0, 1], n_targets=1)[0]
    assert one[0][0] == 100.0 and 1 not in one  # the best box starts it; a far box does not continue it
    assert box_iou(a(0), a(10)) == pytest.approx(200 / 600)


def test_instances_are_matched_to_the_best_scoring_estimates_first():
    pts = np.array([[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
    pose = lambda x: np.block([[np.eye(3), np.array([[x], [0], [1.0]])], [np.zeros((1, 3)), np.ones((1, 1))]])
    est = lambda x, s: (np.eye(3), np.array([x, 0, 1.0]), s)
    # the 0.9 estimate lies nearest the second instance; the 0.5 one takes the first; None is no estimate
    assert match_instances([est(0.05, 0.5), None, est(0.21, 0.9)], [pose(0.0), pose(0.2)], pts) == [0, 2]
    assert match_instances([est(0.0, 0.5)], [pose(0.0), pose(0.2)], pts) == [0, None]


def test_vsd_matches_on_its_own_error_below_the_threshold_as_sixd_toolkit():
    # errors[e, g]: estimate 1 (score 0.9) goes first and takes its best instance, 1 (0.05); estimate 0 then
    # takes instance 0 (0.2, below 0.3)
    errors = np.array([[0.2, 0.25], [0.1, 0.05]])
    match, scored = match_below_threshold(errors, [0.5, 0.9])
    assert match == [0, 1] and scored.tolist() == pytest.approx([0.2, 0.05])
    # the better-scoring estimate chooses first (instance 0), though estimate 0 fits it as well
    match, scored = match_below_threshold(np.array([[0.1, 0.2], [0.1, 0.9]]), [0.5, 0.9])
    assert match == [1, 0] and scored.tolist() == pytest.approx([0.1, 0.2])
    # above the threshold nothing matches: scored with the smallest error of the unmatched kept estimates
    match, scored = match_below_threshold(np.array([[0.5], [0.4]]), [0.9, 0.8])
    assert match == [None] and scored.tolist() == pytest.approx([0.5])  # only the best estimate is kept (1 instance)
    # an instance that is not valid (< 10 % visible) is never matched; no estimate at all scores 1
    match, scored = match_below_threshold(np.array([[0.05, 0.6]]), [0.9], valid=[False, True])
    assert match == [None, None] and scored.tolist() == pytest.approx([0.05, 0.6])
    match, scored = match_below_threshold(np.zeros((0, 2)), [])
    assert match == [None, None] and scored.tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="one flag per instance"):
        match_below_threshold(errors, [0.5, 0.9], valid=[True])


def test_protocol_files_and_results_names(tmp_path):
    (tmp_path / "t.json").write_text(json.dumps([{"scene_id": 48, "im_id": 1, "obj_id": 2, "inst_count": 1},
                                                 {"scene_id": 48, "im_id": 1, "obj_id": 5, "inst_count": 2}]))
    targets = read_test_targets(tmp_path / "t.json")
    assert targets == {(48, 1): {2: 1, 5: 2}}
    scored = ScoredFrames(targets)
    assert scored(48, 1, 5) and not scored(48, 1, 3) and not scored(48, 2, 2)
    (tmp_path / "k.txt").write_text("0048/000001\n0059/001234\n\n")
    assert read_keyframes(tmp_path / "k.txt") == {(48, 1), (59, 1234)}
    (tmp_path / "bad.txt").write_text("0048-000001\n")
    with pytest.raises(ValueError, match="line 1"):
        read_keyframes(tmp_path / "bad.txt")
    assert bop_results_name("rbpf-rgbd", "tless", "test_primesense") == "rbpf-rgbd_tless-test-primesense.csv"
    assert parse_bop_results_name("rbpf-rgbd_tless-test-primesense.csv")["split_type"] == "primesense"
    with pytest.raises(ValueError, match="dataset name 'my_data' holds '_' or '-'"):
        bop_results_name("rbpf-rgb", "my_data", "test")
    from trainers.evaluate import EvaluateError, _validate  # refused before any job, not at the collect step

    with pytest.raises(EvaluateError, match="dataset.name='my-data' / method=.*: BOP results name"):
        _validate(compose("evaluate", ["dataset.name=my-data", f"dataset.root={tmp_path}"]))
    bad = tmp_path / "rbpf-rgb_synth-test.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1\n"
                   "1,0,2,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.2\n")
    with pytest.raises(ValueError, match="one time per image"):
        check_bop_results_csv(bad)
    bad.write_text("scene_id,im_id,obj_id,score,R,t\n")
    with pytest.raises(ValueError, match="first line"):
        check_bop_results_csv(bad)
    with pytest.raises(ValueError, match="named"):
        check_bop_results_csv(tmp_path / "rbpf_rgb_synth-test.csv")


def _has(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", pytest.param("submitit_local", marks=pytest.mark.skipif(
    not _has("hydra_plugins.hydra_submitit_launcher"),
    reason="the SLURM launcher is the optional extra: pip install -e '.[slurm]'"))])
def test_shards_on_a_launcher_then_collect_give_the_sequential_table(bench, full_run, launcher):
    """Scale-out as the README gives it: a multirun of shards on a Hydra launcher (joblib on one machine;
    submitit's local executor runs the very code path of ``hydra/launcher=submitit_slurm``), then collect."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = bench["out"] / f"sharded_{launcher}"
    common = ["preset=smoke", "filter=rgbd", f"dataset.root={bench['root']}", "dataset.name=synth",
              "object.models=models_cad", f"paths.outputs={bench['out']}", "progress=false", f"output.dir={out}",
              "evaluation.vsd=true"]
    sweep = ["shard.index=0,1", "shard.count=2", "action=track", f"hydra/launcher={launcher}",
             f"hydra.sweep.dir={out / 'sweep'}"]
    if launcher == "joblib":
        sweep.append("hydra.launcher.n_jobs=2")
    for args in (["-m", *common, *sweep], [*common, "action=collect"]):
        done = subprocess.run([sys.executable, "-m", "trainers.evaluate", *args], cwd=root,
                              capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-2000:]
    sharded = json.loads((out / "tables.json").read_text())
    sequential = json.loads((bench["out"] / "full" / "tables.json").read_text())
    assert sharded["rows"] == sequential["rows"] and sharded["all"] == sequential["all"]
    assert len(list((out / "jobs").glob("*/scores.json"))) == 6


def test_stand_in_boxes_follow_the_group_s_jitter_reproducibly(bench):
    """boxes=gt in the dataset runner: without jitter each instance's annotated amodal box (BOP's extreme mask
    pixels, so half a pixel out on each side); with boxes.centre_noise / scale_noise shifted boxes, the same on a
    rerun."""
    from datamodules.bop import BopSequence
    from datamodules.bop_protocol import Job
    from trainers.evaluate import _candidates

    root = bench["root"]
    seq = BopSequence(root, "test", 3, obj_id=1)
    job = Job(3, 1, 2)
    exact = _candidates(compose("evaluate", [f"dataset.root={root}"]), seq, job)
    truth, _ = _true_boxes(root, 3, 1)
    for im_id, boxes in exact.items():
        expected = sorted(tuple(b + np.array([-0.5, -0.5, 0.5, 0.5])) for _, b in truth[im_id])
        assert sorted(tuple(b) for b, _ in boxes) == expected
    noisy = [_candidates(compose("evaluate", [f"dataset.root={root}", "boxes.centre_noise=0.05",
                                              "boxes.scale_noise=0.1"]), seq, job) for _ in range(2)]
    assert noisy[0].keys() == exact.keys()
    for im_id in exact:
        a, b = np.array([x for x, _ in noisy[0][im_id]]), np.array([x for x, _ in noisy[1][im_id]])
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(a, np.array([x for x, _ in exact[im_id]]))
