"""Synthetic BOP sequence generator: round trip through the BOP reader, smoothness, occlusion, depth, seeds."""

import filecmp
import inspect
import json
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from datamodules.bop import BopSequence, read_models_info
from datamodules.synthetic import (
    PRESETS,
    SequenceConfig,
    camera_trajectory,
    generate_sequence,
    main,
    object_trajectory,
)
from rbpf.objects import default_object
from rbpf.render import Renderer

CONF = Path(__file__).resolve().parents[1] / "conf" / "data"
SMALL = dict(width=320, height=240, fx=286.2, fy=286.8)


@pytest.fixture(scope="module")
def renderer():
    with Renderer(320, 240) as r:
        yield r


@pytest.fixture(scope="module")
def model():
    return default_object()


def _steps(T):
    dt = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("kji,kjl->kil", T[:-1, :3, :3], T[1:, :3, :3])
    dr = Rotation.from_matrix(rel).magnitude()
    return dt, dr


def test_round_trip_poses_intrinsics_and_models(tmp_path, renderer, model):
    config = SequenceConfig(n_frames=6, n_occluders=1, full_occlusion=(), seed=3, **SMALL)
    scene = generate_sequence(tmp_path, [model], config, renderer=renderer)
    assert scene == tmp_path / "test" / "000000"
    seq = BopSequence.from_scene_dir(scene, load_masks=True)
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    rng = np.random.default_rng(3)
    camera_trajectory(rng, config)  # the generator draws the camera first, then the objects
    radius = np.linalg.norm(model.mesh.vertices, axis=1).max()
    expected = object_trajectory(rng, config, radius)
    assert len(seq) == 6
    for k, frame in enumerate(seq):
        np.testing.assert_array_equal(frame.intrinsics.K, config.intrinsics().K)
        assert (frame.intrinsics.width, frame.intrinsics.height) == (320, 240)
        (ann,) = frame.objects
        assert ann.obj_id == 1
        np.testing.assert_allclose(ann.pose, expected[k], rtol=0, atol=1e-12)
        assert ann.mask.sum() == info[str(k)][0]["px_count_visib"]
        assert ann.visib_fract == pytest.approx(info[str(k)][0]["px_count_visib"] / info[str(k)][0]["px_count_all"])
        assert len(gt[str(k)]) == 1
    visib = BopSequence.from_scene_dir(scene, box="visib", load_masks=True)[2].objects[0]
    ys, xs = np.nonzero(visib.mask)
    np.testing.assert_array_equal(visib.box, [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
    diam = read_models_info(tmp_path / "models")[1].diameter
    assert diam == pytest.approx(model.diameter, abs=1e-12)
    assert (tmp_path / "models" / "obj_000001.ply").is_file()


def test_trajectories_are_smooth_and_in_view():
    config = SequenceConfig(n_frames=300, speed_min=0.05, speed_max=0.3, angular_speed_min_deg=20,
                            angular_speed_max_deg=90, **SMALL)
    radius = 0.07
    for seed in range(3):
        T = object_trajectory(np.random.default_rng(seed), config, radius)
        dt, dr = _steps(T)
        assert dt.max() <= 0.3 / 30 + 1e-12 and dr.max() <= np.deg2rad(90) / 30 + 1e-9
        assert np.median(dt) >= 0.05 / 30 and dr.min() >= np.deg2rad(20) / 30 - 1e-9
        # Smooth: velocity changes little from frame to frame (no jumps).
        assert np.abs(np.diff(dt)).max() < 0.2 * 0.3 / 30
        z = T[:, 2, 3]
        assert z.min() >= config.z_min - 1e-9 and z.max() <= config.z_max + 1e-9
        K = config.intrinsics()
        u = K.fx * T[:, 0, 3] / z + K.cx
        assert (np.abs(u - K.cx) + K.fx * radius / z).max() < K.width / 2
        np.testing.assert_allclose(np.einsum("kji,kjl->kil", T[:, :3, :3], T[:, :3, :3]),
                                   np.tile(np.eye(3), (300, 1, 1)), atol=1e-9)


def test_full_occlusion_span_and_depth_noise(tmp_path, renderer, model):
    config = SequenceConfig(n_frames=8, n_occluders=0, full_occlusion=((3, 3),), occlusion_ramp=0,
                            depth_noise_std=0.004, depth_dropout=0.05, background_depth=1.5, seed=1, **SMALL)
    scene = generate_sequence(tmp_path, [model], config, renderer=renderer)
    info = json.loads((scene / "scene_gt_info.json").read_text())
    visib = np.array([info[str(k)][0]["visib_fract"] for k in range(8)])
    assert (visib[3:6] < 0.01).all(), visib
    assert (visib[[0, 1, 2, 6, 7]] > 0.5).all(), visib
    frame = BopSequence.from_scene_dir(scene, load_masks=True)[0]
    wall = frame.depth[~frame.objects[0].mask]
    missing = wall == 0
    assert abs(missing.mean() - 0.05) < 0.01
    assert np.std(wall[~missing] - 1.5) == pytest.approx(0.004, rel=0.1)
    on_object = frame.depth[frame.objects[0].mask]
    assert 0.2 < np.median(on_object[on_object > 0]) < 1.1


def test_same_seed_identical_files_and_different_seed_differs(tmp_path, renderer, model):
    config = SequenceConfig(n_frames=5, n_occluders=2, full_occlusion=((2, 1),), occlusion_ramp=1,
                            camera_motion=True, seed=7, **SMALL)
    a = generate_sequence(tmp_path / "a", [model], config, renderer=renderer)
    b = generate_sequence(tmp_path / "b", [model], config, renderer=renderer)
    c = generate_sequence(tmp_path / "c", [model], SequenceConfig(**{**config.__dict__, "seed": 8}), renderer=renderer)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 3 + 1 + 5 * 4  # json files, config, rgb/depth/mask/mask_visib per frame
    _, mismatch, errors = filecmp.cmpfiles(a, b, [str(f) for f in files], shallow=False)
    assert mismatch == [] and errors == []
    assert not filecmp.cmp(a / "rgb" / "000000.png", c / "rgb" / "000000.png", shallow=False)


def test_camera_motion_moves_camera_and_world_trajectory_stays_smooth(tmp_path, renderer, model):
    config = SequenceConfig(n_frames=8, n_occluders=0, full_occlusion=(), camera_motion=True,
                            camera_rotation_deg=5.0, seed=2, **SMALL)
    scene = generate_sequence(tmp_path, [model], config, renderer=renderer)
    cams = json.loads((scene / "scene_camera.json").read_text())
    seq = BopSequence.from_scene_dir(scene, load_depth=False)
    T_w2c = np.tile(np.eye(4), (8, 1, 1))
    for k in range(8):
        T_w2c[k, :3, :3] = np.reshape(cams[str(k)]["cam_R_w2c"], (3, 3))
        T_w2c[k, :3, 3] = np.asarray(cams[str(k)]["cam_t_w2c"]) / 1000
    np.testing.assert_allclose(T_w2c[0], np.eye(4), atol=1e-12)
    assert Rotation.from_matrix(T_w2c[-1, :3, :3]).magnitude() > np.deg2rad(0.1)
    world = np.stack([np.linalg.inv(T_w2c[k]) @ seq[k].objects[0].pose for k in range(8)])
    dt, dr = _steps(world)
    assert dt.max() <= config.speed_max / 30 + 1e-9 and dr.max() <= np.deg2rad(config.angular_speed_max_deg) / 30 + 1e-9


def test_cli_writes_a_sequence(tmp_path, capsys):
    main(["--out", str(tmp_path), "--frames", "3", "--seed", "0", "--width", "160", "--height", "120"])
    assert str(tmp_path / "test" / "000000") in capsys.readouterr().out
    assert len(BopSequence(tmp_path, "test", 0)) == 3


def test_cli_keeps_the_occlusion_where_the_preset_has_it_in_a_short_sequence(tmp_path, capsys):
    """``--frames 8``: the medium preset's frames 40–47 of 60 become frame 5 of 8 (they were clamped to all 8
    frames, the object never visible, silently: found 2026-12-25)."""
    from datamodules.synthetic import occlusion_spans_for

    medium = SequenceConfig.from_preset("medium")
    assert medium.full_occlusion == ((40, 8),) and medium.n_frames == 60
    assert occlusion_spans_for(medium, 8) == ((5, 1),) and occlusion_spans_for(medium, 60) == ((40, 8),)
    assert occlusion_spans_for(medium, 120) == ((80, 16),) and occlusion_spans_for(medium, 2) == ()
    main(["--out", str(tmp_path), "--frames", "8", "--seed", "0", "--width", "160", "--height", "120"])
    assert "fully occluded in frames 5-5" in capsys.readouterr().out
    seq = BopSequence(tmp_path, "test", 0)
    visible = [seq[k].objects[0].visib_fract > 0.2 for k in range(8)]  # the panel slides in and out around it
    assert all(visible[:4]) and not visible[5]


def test_config_validation():
    with pytest.raises(ValueError, match="full_occlusion"):
        SequenceConfig(n_frames=10, full_occlusion=((8, 5),))
    with pytest.raises(ValueError, match="z_min"):
        SequenceConfig(z_min=1.2, z_max=1.0)
    with pytest.raises(ValueError, match="unknown keys \\['speed'\\]"):
        SequenceConfig.from_mapping({"speed": 1.0})
    with pytest.raises(ValueError, match="unknown difficulty"):
        SequenceConfig.from_preset("extreme")


def test_yaml_configs_match_code():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import trainers  # noqa: F401  (registers the schema synthetic.yaml builds on)

    raw = OmegaConf.to_container(OmegaConf.load(CONF / "synthetic.yaml"))
    assert raw.pop("seed") == "${seed}"  # the run's seed (track.yaml), 0 by default
    assert set(raw) == {"defaults"}  # everything else comes from SequenceConfig itself
    with initialize_config_dir(config_dir=str(CONF.parent), version_base=None):
        medium = compose(overrides=["+data=synthetic", "+seed=0"]).data
        assert SequenceConfig.from_mapping(OmegaConf.to_container(medium, resolve=True)) == SequenceConfig()  # 1:1, same defaults
        for name in ("easy", "hard"):
            cfg = compose(overrides=[f"+data=synthetic_{name}", "+seed=0"]).data
            assert instantiate(cfg) == SequenceConfig.from_preset(name)
        assert SequenceConfig.from_preset("medium") == SequenceConfig()
        assert set(PRESETS) == {"easy", "medium", "hard"}
        from datamodules.bop import BopSequence as Bop
        from datamodules.video import VideoSequence
        from datamodules.ycbv import YcbvSequence

        for name, target in (("ycbv", Bop), ("tless", Bop), ("ycb_video", YcbvSequence), ("video", VideoSequence)):
            cfg = OmegaConf.load(CONF / f"{name}.yaml")
            params = set(inspect.signature(target).parameters)
            keys = set(cfg) - {"_target_"}
            assert keys == params, (name, keys ^ params)
            assert cfg._target_ == f"{target.__module__}.{target.__name__}"
