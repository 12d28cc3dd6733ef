"""BOP reader on a small hand-written BOP folder with known values (mm on disk → metres in memory)."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from datamodules.bop import (
    BopDataset,
    BopSequence,
    DatasetFormatError,
    bop_box_to_xyxy,
    mask_bop_box,
    read_models_info,
)

K = [500.0, 0.0, 40.5, 0.0, 510.0, 30.25, 0.0, 0.0, 1.0]
R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def write_scene(root, ext=".png", grey=False):
    scene = root / "test" / "000003"
    for sub in ("rgb", "depth", "mask_visib"):
        (scene / sub).mkdir(parents=True)
    (root / "models").mkdir()
    (root / "models" / "models_info.json").write_text(json.dumps({
        "1": {"diameter": 172.5, "size_x": 100.0, "size_y": 50.0, "size_z": 20.0,
              "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 4.0, 0, 0, 1, 0, 0, 0, 0, 1]]},
        "2": {"diameter": 80.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 12.0]}]},
    }))
    camera, gt, info = {}, {}, {}
    for im_id in (0, 5):
        camera[str(im_id)] = {"cam_K": K, "depth_scale": 0.1}
        gt[str(im_id)] = [
            {"obj_id": 1, "cam_R_m2c": R.reshape(-1).tolist(), "cam_t_m2c": [10.0, -20.0, 700.0 + im_id]},
            {"obj_id": 2, "cam_R_m2c": np.eye(3).reshape(-1).tolist(), "cam_t_m2c": [0.0, 0.0, 900.0]},
        ]
        info[str(im_id)] = [
            {"bbox_obj": [10, 20, 30, 15], "bbox_visib": [12, 20, 28, 15], "visib_fract": 0.8,
             "px_count_visib": 400},
            {"bbox_obj": [50, 5, 10, 10], "bbox_visib": [-1, -1, -1, -1], "visib_fract": 0.0,
             "px_count_visib": 0},
        ]
        shape = (60, 80) if grey else (60, 80, 3)
        iio.imwrite(scene / "rgb" / f"{im_id:06d}{ext}", np.full(shape, 100 + im_id, np.uint8))
        iio.imwrite(scene / "depth" / f"{im_id:06d}.png", np.full((60, 80), 7000, np.uint16))
        mask = np.zeros((60, 80), np.uint8)
        mask[20:36, 12:41] = 255
        iio.imwrite(scene / "mask_visib" / f"{im_id:06d}_000000.png", mask)
        iio.imwrite(scene / "mask_visib" / f"{im_id:06d}_000001.png", np.zeros((60, 80), np.uint8))
    for name, table in (("scene_camera", camera), ("scene_gt", gt), ("scene_gt_info", info)):
        (scene / f"{name}.json").write_text(json.dumps(table))
    return scene


def test_sequence_units_and_fields(tmp_path):
    write_scene(tmp_path)
    seq = BopSequence(tmp_path, "test", 3, load_masks=True)
    assert len(seq) == 2 and seq.im_ids == [0, 5]
    f = seq[1]
    assert (f.scene_id, f.im_id) == (3, 5)
    np.testing.assert_array_equal(f.intrinsics.K, np.array(K).reshape(3, 3))
    assert (f.intrinsics.width, f.intrinsics.height) == (80, 60)
    assert f.image.shape == (60, 80, 3) and f.image[0, 0, 0] == 105
    np.testing.assert_allclose(f.depth, 0.7, rtol=1e-6)  # 7000 · 0.1 mm
    a, b = f.objects
    np.testing.assert_array_equal(a.pose[:3, :3], R)
    np.testing.assert_allclose(a.pose[:3, 3], [0.010, -0.020, 0.705])
    np.testing.assert_array_equal(a.pose[3], [0, 0, 0, 1])
    np.testing.assert_allclose(a.box, [9.5, 19.5, 40.5, 35.5])  # bbox_obj, edge to edge
    assert a.visib_fract == 0.8 and b.visib_fract == 0.0
    assert a.mask.sum() == 16 * 29 and not b.mask.any()
    assert [o.obj_id for o in seq[0].objects] == [1, 2]


def test_obj_filter_visib_box_and_iteration(tmp_path):
    write_scene(tmp_path)
    seq = BopSequence(tmp_path, "test", 3, obj_id=2, box="visib", load_depth=False)
    frames = list(seq)
    assert len(frames) == 2 and all(len(f.objects) == 1 and f.objects[0].obj_id == 2 for f in frames)
    assert frames[0].objects[0].box is None and frames[0].depth is None  # bbox_visib [-1]*4 → None
    assert BopSequence(tmp_path, "test", 3, obj_id=1, box="visib")[-1].objects[0].box[0] == 11.5


def test_jpg_and_grey_images(tmp_path):
    write_scene(tmp_path, ext=".jpg", grey=True)
    f = BopSequence(tmp_path, "test", 3)[0]
    assert f.image.shape == (60, 80, 3)


def test_mask_box_and_xyxy_are_inverse():
    mask = np.zeros((20, 30), bool)
    mask[4:9, 7:19] = True
    box = mask_bop_box(mask)
    assert box == [7, 4, 11, 4]
    np.testing.assert_array_equal(bop_box_to_xyxy(box), [6.5, 3.5, 18.5, 8.5])  # pixel edges
    assert mask_bop_box(np.zeros((3, 3), bool)) == [-1, -1, -1, -1]


def test_models_info_in_metres(tmp_path):
    write_scene(tmp_path)
    info = read_models_info(tmp_path / "models")
    assert info[1].diameter == pytest.approx(0.1725)
    np.testing.assert_allclose(info[1].extents, [0.1, 0.05, 0.02])
    assert info[1].symmetries_discrete.shape == (1, 4, 4)
    assert info[1].symmetries_discrete[0, 1, 3] == pytest.approx(0.004)
    axis, offset = info[2].symmetries_continuous[0]
    np.testing.assert_array_equal(axis, [0, 0, 1])
    np.testing.assert_allclose(offset, [0, 0, 0.012])
    assert info[2].extents is None and info[2].symmetries_discrete.shape == (0, 4, 4)


def test_dataset_lists_scenes(tmp_path):
    write_scene(tmp_path)
    (tmp_path / "test" / "000007").mkdir()
    ds = BopDataset(tmp_path, "test")
    assert ds.scene_ids == [3, 7] and len(ds) == 2
    assert len(ds.sequence(3)) == 2
    assert set(ds.models_info()) == {1, 2}
    with pytest.raises(FileNotFoundError, match="obj_000001.ply"):
        ds.model_path(1)


def test_from_scene_dir(tmp_path):
    scene = write_scene(tmp_path)
    seq = BopSequence.from_scene_dir(scene, obj_id=1)
    assert (seq.root, seq.split, seq.scene_id) == (tmp_path, "test", 3)


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="000003"):
        BopSequence(tmp_path, "test", 3)
    scene = write_scene(tmp_path)
    with pytest.raises(ValueError, match="object 9 is not annotated"):
        BopSequence(tmp_path, "test", 3, obj_id=9)
    with pytest.raises(ValueError, match="box must be"):
        BopSequence(tmp_path, "test", 3, box="full")
    gt = json.loads((scene / "scene_gt.json").read_text())
    del gt["5"][0]["cam_t_m2c"]
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(DatasetFormatError, match="scene_gt.json: image 5 instance 0 has no field 'cam_t_m2c'"):
        BopSequence(tmp_path, "test", 3)[1]
    (scene / "depth" / "000000.png").unlink()
    with pytest.raises(FileNotFoundError, match="depth"):
        BopSequence(tmp_path, "test", 3)[0]
    (scene / "scene_camera.json").write_text("{not json")
    with pytest.raises(DatasetFormatError, match="scene_camera.json is not valid JSON"):
        BopSequence(tmp_path, "test", 3)
    (scene / "scene_camera.json").unlink()
    with pytest.raises(FileNotFoundError, match="scene_camera.json: expected"):
        BopSequence(tmp_path, "test", 3)


def test_object_of_a_bop_dataset_in_metres_with_its_symmetry(tmp_path):
    import trimesh

    from conftest import compose
    from datamodules.bop import bop_object
    from trainers.jobs import build_object

    models = tmp_path / "models"
    models.mkdir()
    cyl = trimesh.creation.cylinder(radius=30.0, height=80.0)  # millimetres, like every BOP mesh
    cyl.export(models / "obj_000002.ply")
    diameter = float(np.hypot(60.0, 80.0))
    (models / "models_info.json").write_text(json.dumps({"2": {"diameter": diameter, "symmetries_continuous": [
        {"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}))
    obj = bop_object(tmp_path, 2)
    assert obj.name == "obj_000002" and obj.diameter == pytest.approx(diameter / 1000, rel=0.02)
    assert obj.symmetry.kind == "continuous" and np.allclose(obj.symmetry.axis, [0, 0, 1])
    cfg = compose("train", ["object=bop", f"object.bop_root={tmp_path}", "object.obj_id=2"])
    assert cfg.object.name == "ycbv_obj_2" and cfg.paths.models.endswith("models/ycbv_obj_2/cpu")
    assert build_object(cfg.object).digest == bop_object(tmp_path, 2, name="ycbv_obj_2").digest
    with pytest.raises(FileNotFoundError, match="obj_000009.ply"):
        bop_object(tmp_path, 9)
    assert len(obj.symmetry.transforms) == 1  # the axis alone
    # a continuous symmetry with a discrete flip across it (as T-LESS declares): both kept
    flip = [1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]
    (models / "models_info.json").write_text(json.dumps({"2": {"diameter": diameter, "symmetries_continuous": [
        {"axis": [0, 0, 1], "offset": [0, 0, 0]}], "symmetries_discrete": [flip]}}))
    both = bop_object(tmp_path, 2).symmetry
    assert both.kind == "continuous" and len(both.transforms) == 2
    assert np.allclose(both.transforms[0], np.eye(4)) and np.allclose(both.transforms[1], np.reshape(flip, (4, 4)))


def test_model_points_are_every_vertex_of_the_ply_in_metres(tmp_path):
    """BOP's ADD / ADD-S points: all vertices as stored (a seam's duplicate vertex kept), millimetres → metres."""
    import trimesh

    from datamodules.bop import DatasetFormatError, model_points

    models = tmp_path / "models"
    models.mkdir()
    vertices = np.array([[0, 0, 0], [10, 0, 0], [0, 20, 0], [0, 0, 30], [10, 0, 0]], float)  # the last twice
    faces = np.array([[0, 1, 2], [0, 2, 3], [3, 2, 4]])
    trimesh.Trimesh(vertices, faces, process=False).export(models / "obj_000001.ply")
    assert np.allclose(model_points(tmp_path, 1), vertices / 1000)
    (models / "obj_000002.ply").write_text("not a ply\n")
    with pytest.raises(DatasetFormatError, match="obj_000002.ply"):
        model_points(tmp_path, 2)
    with pytest.raises(FileNotFoundError, match="obj_000003.ply"):
        model_points(tmp_path, 3)
