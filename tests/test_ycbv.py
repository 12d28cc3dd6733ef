"""YCB-Video reader against the real sample frame in ../shared/assets/ycb_video_sample."""

import json
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import scipy.io
import torch

from datamodules.bop import DatasetFormatError
from datamodules.ycbv import YcbvSequence, read_meta, read_points_xyz
from rbpf.camera import project

ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
SAMPLE = ASSETS / "ycb_video_sample"
META = SAMPLE / "data" / "0000" / "000001-meta.mat"

pytestmark = pytest.mark.skipif(not SAMPLE.is_dir(), reason=f"real YCB-Video sample not found at {SAMPLE}")


@pytest.fixture(scope="module")
def frame():
    return YcbvSequence(SAMPLE, "0000")[0]


def test_poses_and_intrinsics_match_raw_meta(frame):
    raw = scipy.io.loadmat(META)
    assert [a.obj_id for a in frame.objects] == [8, 14, 21]
    for k, ann in enumerate(frame.objects):
        np.testing.assert_array_equal(ann.pose[:3, :], raw["poses"][:, :, k])
        np.testing.assert_array_equal(ann.pose[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(frame.intrinsics.K, raw["intrinsic_matrix"])
    assert (frame.intrinsics.width, frame.intrinsics.height) == (640, 480)
    assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8


def test_depth_in_metres_and_boxes(frame):
    import imageio.v3 as iio

    raw = iio.imread(SAMPLE / "data" / "0000" / "000001-depth.png")
    np.testing.assert_allclose(frame.depth, raw / 10000.0, rtol=1e-6)
    # The foam brick sits at z ≈ 0.534 m; the median depth inside its mask is its front surface.
    brick = frame.annotation(21)
    assert abs(np.median(frame.depth[brick.mask & (frame.depth > 0)]) - brick.pose[2, 3]) < 0.03
    np.testing.assert_allclose(brick.box, [378.89, 214.97, 539.54, 404.11])
    assert frame.annotation(8).box[0] == pytest.approx(185.27)


def _fraction_in_mask(frame, obj_id):
    ann = frame.annotation(obj_id)
    seq = YcbvSequence(SAMPLE, "0000", load_depth=False)
    pts = torch.as_tensor(seq.model_points(obj_id))
    cam = pts @ torch.as_tensor(ann.pose[:3, :3]).T + torch.as_tensor(ann.pose[:3, 3])
    uv = project(cam, frame.intrinsics.tensor(torch.float64)).round().long().numpy()
    h, w = ann.mask.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    hits = np.zeros(len(uv), dtype=bool)
    hits[inside] = ann.mask[uv[inside, 1], uv[inside, 0]]
    return hits.mean()


def test_projected_model_points_land_in_label_masks(frame):
    fractions = {name: _fraction_in_mask(frame, i) for name, i in (("gelatin", 8), ("mug", 14), ("brick", 21))}
    print("fraction of projected points.xyz inside label mask:", fractions)
    assert fractions["brick"] >= 0.95
    assert fractions["gelatin"] >= 0.95
    assert 0.6 < fractions["mug"] < 0.9  # the mug is partly occluded in this frame


def test_projected_origin_equals_center(frame):
    raw = scipy.io.loadmat(META)
    t = torch.as_tensor(np.stack([a.pose[:3, 3] for a in frame.objects]))
    uv = project(t, frame.intrinsics.tensor(torch.float64)).numpy()
    np.testing.assert_allclose(uv, raw["center"], atol=1e-6)


def test_obj_id_filter_and_class_names():
    seq = YcbvSequence(SAMPLE, "0000", obj_id=14, load_depth=False, load_masks=False)
    f = seq[0]
    assert [a.obj_id for a in f.objects] == [14] and f.objects[0].mask is None and f.depth is None
    assert seq.class_name(14) == "025_mug" and len(seq) == 1
    with pytest.raises(IndexError):
        seq[1]


def test_points_xyz_shape():
    pts = read_points_xyz(SAMPLE / "models" / "061_foam_brick" / "points.xyz")
    assert pts.shape == (2621, 3)
    # Foam brick is about 5 × 7.5 × 5 cm.
    assert 0.04 < np.ptp(pts, axis=0).max() < 0.1


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="data/9999"):
        YcbvSequence(SAMPLE, "9999")
    with pytest.raises(FileNotFoundError, match="points.xyz"):
        read_points_xyz(tmp_path / "points.xyz")
    scipy.io.savemat(tmp_path / "bad-meta.mat", {"cls_indexes": np.array([[1]])})
    with pytest.raises(DatasetFormatError, match="lacks fields"):
        read_meta(tmp_path / "bad-meta.mat")
    (tmp_path / "pts.xyz").write_text("1 2\n3 4\n")
    with pytest.raises(DatasetFormatError, match="3 numbers"):
        read_points_xyz(tmp_path / "pts.xyz")


def test_the_ycb_video_reader_and_the_bop_reader_agree_on_the_sample(frame, tmp_path):
    """The sample written as a BOP scene (datamodules.ycbv.write_bop_scene) reads back through datamodules.bop
    with the same poses, intrinsics, image and depth as the YCB-Video-layout reader."""
    from datamodules.bop import BopSequence
    from datamodules.ycbv import write_bop_scene

    scene = write_bop_scene(SAMPLE, "0000", tmp_path / "ycbv")
    bop = BopSequence.from_scene_dir(scene, load_masks=False)
    assert (bop.scene_id, bop.im_ids) == (0, [1]) and YcbvSequence(SAMPLE, "0000").im_ids == [1]  # the same ids
    other = bop[0]
    assert (other.scene_id, other.im_id) == (frame.scene_id, frame.im_id) == (0, 1)
    np.testing.assert_array_equal(other.intrinsics.K, frame.intrinsics.K)
    np.testing.assert_array_equal(other.intrinsics.K, scipy.io.loadmat(META)["intrinsic_matrix"])
    assert [a.obj_id for a in other.objects] == [a.obj_id for a in frame.objects] == [8, 14, 21]
    for a, b in zip(other.objects, frame.objects):
        np.testing.assert_array_equal(a.pose[:3, :3], b.pose[:3, :3])
        np.testing.assert_allclose(a.pose[:3, 3], b.pose[:3, 3], rtol=0, atol=1e-12)  # mm on disk, metres read
        assert a.visib_fract == 1.0
    np.testing.assert_array_equal(other.image, frame.image)
    np.testing.assert_allclose(other.depth, frame.depth, rtol=1e-6)
    # the amodal box of -box.txt survives BOP's pixel-index rounding to within a pixel
    np.testing.assert_allclose(other.objects[2].box, frame.annotation(21).box, atol=1.0)


def test_the_bop_reader_reads_a_bop_scene_written_by_hand_from_the_raw_meta(frame, tmp_path):
    """The same frame as a BOP scene written here from scipy's raw ``-meta.mat`` by the BOP format's own rules
    (``cam_R_m2c`` row-major, ``cam_t_m2c`` in mm, ``cam_K`` row-major, depth in units of ``depth_scale`` mm),
    without datamodules.ycbv: the BOP reader and the YCB-Video reader then agree on poses, K and depth."""
    from datamodules.bop import BopSequence

    raw = scipy.io.loadmat(META)
    scene = tmp_path / "test" / "000000"
    (scene / "rgb").mkdir(parents=True)
    (scene / "depth").mkdir()
    shutil.copyfile(SAMPLE / "data" / "0000" / "000001-color.png", scene / "rgb" / "000001.png")
    shutil.copyfile(SAMPLE / "data" / "0000" / "000001-depth.png", scene / "depth" / "000001.png")
    ids = [int(c) for c in raw["cls_indexes"].reshape(-1)]
    gt = [{"obj_id": i, "cam_R_m2c": raw["poses"][:3, :3, k].reshape(-1).tolist(),  # numpy: row-major
           "cam_t_m2c": (raw["poses"][:3, 3, k] * 1000.0).tolist()} for k, i in enumerate(ids)]
    boxes = [[float(v) for v in line.split()[1:]]  # "<class> x0 y0 x1 y1", one row per object of the meta
             for line in (SAMPLE / "data" / "0000" / "000001-box.txt").read_text().splitlines()]
    # BOP's box: the first pixel's index and the index span (pixel i covers [i - 0.5, i + 0.5])
    info = [{"bbox_obj": [round(x0), round(y0), round(x1) - round(x0), round(y1) - round(y0)],
             "bbox_visib": [-1, -1, -1, -1],
             "visib_fract": 1.0} for x0, y0, x1, y1 in boxes]
    camera = {"cam_K": raw["intrinsic_matrix"].reshape(-1).tolist(),
              "depth_scale": 1000.0 / float(raw["factor_depth"].reshape(-1)[0])}  # raw / factor_depth = metres
    for name, table in (("scene_gt", gt), ("scene_gt_info", info), ("scene_camera", camera)):
        (scene / f"{name}.json").write_text(json.dumps({"1": table}))

    other = BopSequence.from_scene_dir(scene, load_masks=False)[0]
    np.testing.assert_array_equal(other.intrinsics.K, frame.intrinsics.K)
    assert [a.obj_id for a in other.objects] == [a.obj_id for a in frame.objects] == [8, 14, 21]
    for k, (a, b) in enumerate(zip(other.objects, frame.objects)):
        np.testing.assert_allclose(a.pose[:3, :], raw["poses"][:, :, k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.pose, b.pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.box, b.box, atol=1.0)  # BOP's integer box, within a pixel of -box.txt
    np.testing.assert_allclose(other.depth, frame.depth, rtol=1e-6)
    # and one pixel by hand: the depth at the first object's projected origin is the raw value / factor_depth
    K, (x, y, z) = raw["intrinsic_matrix"], raw["poses"][:3, 3, 0]
    u, v = int(round(K[0, 0] * x / z + K[0, 2])), int(round(K[1, 1] * y / z + K[1, 2]))
    raw_depth = iio.imread(SAMPLE / "data" / "0000" / "000001-depth.png")
    assert raw_depth[v, u] > 0
    assert other.depth[v, u] == pytest.approx(raw_depth[v, u] / float(raw["factor_depth"].reshape(-1)[0]), rel=1e-6)
