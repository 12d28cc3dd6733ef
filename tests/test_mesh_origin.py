"""Mesh origin (issue 10 §1): the warning on an off-centre origin, ``recentre``, the pose conversions between
the mesh file's frame and the model's, and the dataset seam (ground truth in, BOP estimates out)."""

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from conftest import compose
from datamodules.bop import BopSequence, read_estimates, write_estimates
from rbpf.evaluation import FrameRecord
from rbpf.objects import ObjectModel, Symmetry, default_object, load_object, pose_to_mesh_frame, pose_to_model_frame
from test_bop import write_scene

ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
DRILL = ASSETS / "ycb_models" / "035_power_drill" / "textured_simple_reoriented.obj"
C = np.array([0.05, -0.01, 0.02])  # the box centre of the off-centre test mesh, in its file's frame


def _poses(shape, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (*shape, 1, 1))
    T[..., :3, :3] = Rotation.random(int(np.prod(shape)), random_state=seed).as_matrix().reshape(*shape, 3, 3)
    T[..., :3, 3] = rng.uniform(-0.2, 0.2, (*shape, 3)) + [0, 0, 0.8]
    return T


@pytest.fixture
def off_centre(tmp_path):
    """A 10 × 6 × 4 cm box whose file origin lies |C| ≈ 5.5 cm from its centre."""
    path = tmp_path / "off_centre.ply"
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    box.apply_translation(C)
    box.export(path)
    return path


# -- c. pose conversions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(), (7,), (2, 3)])
def test_pose_conversions_round_trip(shape):
    T = _poses(shape)
    T_model = pose_to_model_frame(T, C)
    assert T_model.shape == T.shape and T_model.dtype == np.float64
    np.testing.assert_array_equal(T_model[..., :3, :3], T[..., :3, :3])
    np.testing.assert_allclose(pose_to_mesh_frame(T_model, C), T, atol=1e-15)
    np.testing.assert_allclose(pose_to_model_frame(pose_to_mesh_frame(T, C), C), T, atol=1e-15)
    before = T.copy()
    pose_to_model_frame(T, C)
    np.testing.assert_array_equal(T, before)  # a new array; the input is left alone


def test_a_model_point_lands_on_the_same_camera_point_in_both_frames():
    T_mesh = _poses((5,), seed=3)
    x_model = np.random.default_rng(1).uniform(-0.05, 0.05, (100, 3))
    x_mesh = x_model + C
    cam_mesh = np.einsum("kij,nj->kni", T_mesh[:, :3, :3], x_mesh) + T_mesh[:, None, :3, 3]
    T_model = pose_to_model_frame(T_mesh, C)
    cam_model = np.einsum("kij,nj->kni", T_model[:, :3, :3], x_model) + T_model[:, None, :3, 3]
    np.testing.assert_allclose(cam_model, cam_mesh, atol=1e-15)


# -- a. warning, b. recentre -----------------------------------------------------------------------------
def _origin_warnings(caplog):
    return [r.getMessage() for r in caplog.records if "origin" in r.getMessage()]


def test_off_centre_origin_warns_with_offset_and_fix(off_centre, caplog):
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        model = ObjectModel.load(off_centre)
    (text,) = _origin_warnings(caplog)
    assert "\n" not in text and str(off_centre) in text
    assert f"{100 * np.linalg.norm(C):.1f} cm" in text and "object.recentre=true" in text
    np.testing.assert_array_equal(model.origin_offset, np.zeros(3))
    assert model.origin_offset.dtype == np.float64


def test_centred_or_recentred_mesh_does_not_warn(off_centre, tmp_path, caplog):
    centred = tmp_path / "centred.ply"
    trimesh.creation.box(extents=(0.1, 0.06, 0.04)).export(centred)
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        ObjectModel.load(centred)
        ObjectModel.load(off_centre, recentre=True)
    assert not _origin_warnings(caplog)


def test_recentre_moves_the_origin_to_the_box_centre(off_centre):
    plain = ObjectModel.load(off_centre)
    model = ObjectModel.load(off_centre, recentre=True)
    np.testing.assert_allclose(model.origin_offset, C, rtol=0, atol=1e-8)
    assert model.origin_offset.shape == (3,) and model.origin_offset.dtype == np.float64
    np.testing.assert_allclose(model.mesh.bounds.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(model.bbox[0], [-0.05, -0.03, -0.02], rtol=0, atol=1e-8)
    np.testing.assert_allclose(model.bbox[1], [0.05, 0.03, 0.02], rtol=0, atol=1e-8)
    np.testing.assert_allclose(model.points, plain.points - C, atol=1e-6)  # float32 points, same sampling
    assert model.diameter == pytest.approx(plain.diameter, abs=1e-12)
    assert model.digest != plain.digest  # it keys the codebook and sequence caches
    assert ObjectModel.load(off_centre, recentre=True).digest == model.digest


def test_recentre_moves_a_symmetry_with_the_mesh(off_centre):
    spec = {"kind": "discrete", "axis": [0, 0, 1], "order": 2, "centre": C.tolist()}  # about the box's own axis
    model = load_object({"name": "brick", "path": str(off_centre), "symmetry": spec, "recentre": True})
    np.testing.assert_allclose(model.symmetry.centre, 0, atol=1e-8)  # float32 .ply vertices
    S = model.symmetry.transforms[1]
    moved = model.mesh.vertices @ S[:3, :3].T + S[:3, 3]
    assert cKDTree(model.mesh.vertices).query(moved)[0].max() < 1e-8  # the box maps onto itself
    assert Symmetry().shifted(C).kind == "none"


def test_recentre_config_key(off_centre):
    assert not load_object({"name": "b", "path": str(off_centre)}).origin_offset.any()  # default false
    model = load_object({"name": "b", "path": str(off_centre), "recentre": True})
    np.testing.assert_allclose(model.origin_offset, C, rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="recentre must be true or false"):
        load_object({"name": "b", "path": str(off_centre), "recentre": "yes"})
    with pytest.raises(ValueError, match="recentre applies to a mesh file"):
        load_object({"name": "default", "path": None, "recentre": True})
    with pytest.raises(ValueError, match=r"scale applies to a mesh file .* got scale=2\.0"):  # it was ignored
        load_object({"name": "default", "path": None, "scale": 2.0})
    assert load_object({"name": "default", "path": None, "scale": 1.0}).diameter > 0


def test_models_built_in_code_have_a_zero_offset():
    model = default_object(n_points=50)
    np.testing.assert_array_equal(model.origin_offset, np.zeros(3))
    assert ObjectModel(model.name, model.mesh, model.points, model.diameter, model.bbox, model.textured,
                       model.symmetry, model.digest).origin_offset.shape == (3,)  # old constructors still work


# -- d. ground truth in, estimates out -------------------------------------------------------------------
def _raw_gt(seq_offset_free: BopSequence):
    return [f.annotation(1).pose for f in seq_offset_free]


def test_bop_reader_gives_ground_truth_in_the_model_frame(tmp_path):
    write_scene(tmp_path)
    raw = _raw_gt(BopSequence(tmp_path, "test", 3, obj_id=1))
    seq = BopSequence(tmp_path, "test", 3, obj_id=1, origin_offset=C)
    for frame, T in zip(seq, raw):
        np.testing.assert_allclose(frame.annotation(1).pose, pose_to_model_frame(T, C), atol=1e-15)
        assert frame.annotation(1).box is not None  # boxes and masks do not depend on the frame
    with pytest.raises(ValueError, match="origin_offset needs obj_id"):
        BopSequence(tmp_path, "test", 3, origin_offset=C)
    with pytest.raises(ValueError, match="origin_offset must be 3 finite numbers"):
        BopSequence(tmp_path, "test", 3, obj_id=1, origin_offset=[0.1, 0.2])


def test_estimates_equal_to_the_converted_gt_are_written_as_the_mesh_frame_gt(tmp_path):
    write_scene(tmp_path)
    raw = _raw_gt(BopSequence(tmp_path, "test", 3, obj_id=1))
    seq = BopSequence(tmp_path, "test", 3, obj_id=1, origin_offset=C)
    # A perfect tracker: its (model-frame) estimate is the converted ground truth.
    records = [FrameRecord(f.im_id, f.annotation(1).pose[:3, :3], f.annotation(1).pose[:3, 3], score=0.9)
               for f in seq]
    path = write_estimates(tmp_path / "estimates.csv", records, seq.scene_id, 1, seq.origin_offset)
    rows = read_estimates(path)
    assert [r["im_id"] for r in rows] == seq.im_ids
    for row, T in zip(rows, raw):
        np.testing.assert_allclose(row["R"], T[:3, :3], atol=1e-8)
        np.testing.assert_allclose(row["t"], T[:3, 3], atol=1e-7)  # the CSV keeps 1e-4 mm
    unconverted = read_estimates(write_estimates(tmp_path / "raw.csv", records, seq.scene_id, 1))
    assert np.abs(unconverted[0]["t"] - raw[0][:3, 3]).max() > 0.01  # without the offset it would be off


def test_track_hands_the_object_offset_to_a_dataset_reader(tmp_path, off_centre):
    from trainers.track import open_sequence

    write_scene(tmp_path)
    cfg = compose("track", ["data=ycbv", f"data.root={tmp_path}", "data.scene_id=3", "data.obj_id=1"])
    raw = _raw_gt(BopSequence(tmp_path, "test", 3, obj_id=1))
    obj = load_object({"name": "b", "path": str(off_centre), "recentre": True})
    seq, obj_id, scene_id = open_sequence(cfg, obj)
    assert (obj_id, scene_id) == (1, 3)
    np.testing.assert_allclose(seq.origin_offset, obj.origin_offset)
    np.testing.assert_allclose(seq[1].annotation(1).pose, pose_to_model_frame(raw[1], obj.origin_offset), atol=1e-15)
    plain, _, _ = open_sequence(cfg, load_object({"name": "b", "path": str(off_centre)}))
    assert not plain.origin_offset.any()
    np.testing.assert_array_equal(plain[1].annotation(1).pose, raw[1])


def test_ycbv_reader_converts_with_an_offset():
    sample = ASSETS / "ycb_video_sample"
    if not sample.is_dir():
        pytest.skip(f"real YCB-Video sample not found at {sample}")
    from datamodules.ycbv import YcbvSequence

    raw = YcbvSequence(sample, "0000", obj_id=21)[0].annotation(21).pose
    pose = YcbvSequence(sample, "0000", obj_id=21, origin_offset=C)[0].annotation(21).pose
    np.testing.assert_allclose(pose, pose_to_model_frame(raw, C), atol=1e-15)
    with pytest.raises(ValueError, match="origin_offset needs obj_id"):
        YcbvSequence(sample, "0000", origin_offset=C)


# -- e. the real power drill -----------------------------------------------------------------------------
@pytest.mark.skipif(not DRILL.is_file(), reason=f"shared test assets not found ({DRILL} is absent)")
def test_power_drill_origin(caplog, capsys):
    spec = {"name": "035_power_drill", "path": str(DRILL), "missing_texture": "uniform"}
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        plain = load_object(spec)
    (text,) = _origin_warnings(caplog)
    measured = np.linalg.norm(plain.mesh.bounds.mean(0))
    assert f"{100 * measured:.1f} cm" in text and "object.recentre=true" in text
    model = load_object({**spec, "recentre": True})
    with capsys.disabled():
        print(f"\npower drill: origin_offset {np.round(model.origin_offset, 4)} m, "
              f"|offset| {100 * np.linalg.norm(model.origin_offset):.2f} cm, diameter {100 * model.diameter:.1f} cm")
    assert 0.085 < np.linalg.norm(model.origin_offset) < 0.10  # ≈ 9.3 cm
    assert np.linalg.norm(model.origin_offset) == pytest.approx(measured, abs=1e-12)
    np.testing.assert_allclose(model.mesh.bounds.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose((model.bbox[0] + model.bbox[1]) / 2, 0, atol=1e-9)
    assert model.digest != plain.digest and model.diameter == pytest.approx(plain.diameter, abs=1e-9)
