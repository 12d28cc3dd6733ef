"""A user's own footage (datamodules.video) and the poses it reports: frame order, frame count, intrinsics
checks, one-line errors naming the file, and re-centred objects reported in the mesh file's frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import imageio.v3 as iio
import numpy as np
import pytest
import yaml

from datamodules.video import VideoSequence, natural_key, read_intrinsics
from rbpf.camera import Intrinsics

K_YAML = {"fx": 50.0, "fy": 50.0, "cx": 15.5, "cy": 11.5}


def _folder(root: Path, names: list[str], size=(24, 32)) -> Path:
    """Images whose red channel holds the number in their name (so the order is readable back)."""
    root.mkdir(parents=True, exist_ok=True)
    for name in names:
        image = np.zeros((*size, 3), np.uint8)
        image[..., 0] = int(Path(name).stem.split("_")[-1])
        iio.imwrite(root / name, image)
    return root


def test_natural_order_of_names():
    names = ["10.png", "2.png", "1.png", "frame_11.png", "frame_9.png", "b.png", "A.png"]
    assert [n for n in sorted(names, key=lambda n: natural_key(Path(n)))] == \
        ["1.png", "2.png", "10.png", "A.png", "b.png", "frame_9.png", "frame_11.png"]


def test_a_folder_is_read_in_natural_order_and_depth_pairs_by_position(tmp_path):
    # ffmpeg's frames/%d.png: plain sorting would give 1, 10, 11, 2, ...
    frames = _folder(tmp_path / "rgb", [f"{i}.png" for i in range(1, 12)])
    depth = tmp_path / "depth"
    depth.mkdir()
    for i in range(1, 12):
        iio.imwrite(depth / f"{i}.png", np.full((24, 32), 100 * i, np.uint16))
    seq = VideoSequence(frames, K_YAML, depth=depth)
    read = [(f.im_id, int(f.image[0, 0, 0]), float(f.depth[0, 0])) for f in seq]
    assert [r[1] for r in read] == list(range(1, 12)) and [r[0] for r in read] == list(range(11))
    assert [r[2] for r in read] == pytest.approx([0.1 * i for i in range(1, 12)])  # 100 i mm, by position
    eight = tmp_path / "depth8"  # an 8-bit "depth" PNG (a visualisation) would read as 0-0.255 m
    eight.mkdir()
    for i in range(1, 12):
        iio.imwrite(eight / f"{i}.png", np.full((24, 32), 100, np.uint8))
    with pytest.raises(ValueError, match=r"depth8/1\.png: an 8-bit depth image holds no metric depth"):
        next(iter(VideoSequence(frames, K_YAML, depth=eight)))


def test_a_video_file_is_counted_by_decoding(tmp_path, monkeypatch):
    import datamodules.video as video

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for i in range(7):
        writer.write(np.full((24, 32, 3), 30 * i, np.uint8))
    writer.release()

    real = cv2.VideoCapture

    class Lying:  # a container whose frame count is an underestimate (as some mp4 / webm headers are)
        def __init__(self, *args):
            self.cap = real(*args)

        def get(self, prop):
            return 3.0 if prop == cv2.CAP_PROP_FRAME_COUNT else self.cap.get(prop)

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(video.cv2, "VideoCapture", Lying)
    assert cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FRAME_COUNT) == 3.0
    seq = VideoSequence(path, K_YAML)
    assert len(seq) == 7 and len(list(seq)) == 7


def test_a_video_that_stops_decoding_part_way_says_so(tmp_path, monkeypatch, caplog):
    import logging

    import datamodules.video as video

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for i in range(7):
        writer.write(np.full((24, 32, 3), 30 * i, np.uint8))
    writer.release()
    seq = VideoSequence(path, K_YAML)  # counted by grabbing: 7 frames
    real = cv2.VideoCapture

    class Corrupt:  # frame 4 grabs but does not decode (a damaged packet)
        def __init__(self, *args):
            self.cap, self.reads = real(*args), 0

        def read(self):
            self.reads += 1
            return (False, None) if self.reads > 4 else self.cap.read()

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(video.cv2, "VideoCapture", Corrupt)
    with caplog.at_level(logging.WARNING, logger="datamodules.video"):
        assert [f.im_id for f in seq] == [0, 1, 2, 3]
    assert f"{path}: decoding stopped at frame 4 of 7" in caplog.text


def test_intrinsics_of_the_wrong_form_are_refused_naming_the_file(tmp_path):
    transposed = tmp_path / "matlab.yaml"
    transposed.write_text(yaml.safe_dump({"K": [[50, 0, 0], [0, 50, 0], [15.5, 11.5, 1]]}))
    with pytest.raises(ValueError, match=r"matlab\.yaml: intrinsic matrix must be .*transposed\?"):
        read_intrinsics(transposed, 32, 24)
    with pytest.raises(ValueError, match=r"intrinsic matrix must be"):
        Intrinsics.from_matrix([[50, 2, 15.5], [0, 50, 11.5], [0, 0, 1]], 32, 24)  # skew: not representable
    width = tmp_path / "width.yaml"
    width.write_text(yaml.safe_dump({**K_YAML, "width": "abc"}))
    with pytest.raises(ValueError, match=r"width\.yaml: width must be an integer \(pixels\), got 'abc'"):
        read_intrinsics(width, 32, 24)
    exact = Intrinsics.from_matrix([[50, 0, 15.5], [0, 60, 11.5], [0, 0, 1]], 32, 24)
    assert (exact.fx, exact.fy, exact.cx, exact.cy) == (50.0, 60.0, 15.5, 11.5)


def test_intrinsics_of_a_resized_video_are_scaled_and_of_a_crop_refused(tmp_path):
    calib = {"fx": 600.0, "fy": 610.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    same = read_intrinsics(calib, 640, 480)
    assert (same.fx, same.fy, same.cx, same.cy) == (600.0, 610.0, 319.5, 239.5)
    # without the calibration's size, a principal point a quarter of the frame off centre (a 640x480 calibration
    # for 1280x720 frames) is refused; a camera cropped off centre states these frames' size and passes
    bare = {k: calib[k] for k in ("fx", "fy", "cx", "cy")}
    with pytest.raises(ValueError, match=r"principal point \(319.5, 239.5\) lies 25 % of the frame from the centre of "
                                         r"the 1280x720 frames: calibrated at another resolution\? add its width"):
        read_intrinsics(bare, 1280, 720)
    cropped = read_intrinsics({**bare, "width": 1280, "height": 720}, 1280, 720)
    assert (cropped.cx, cropped.cy) == (319.5, 239.5)
    near = read_intrinsics({**bare, "cx": 330.0, "cy": 250.0}, 640, 480)  # a real camera's few pixels off centre
    assert (near.cx, near.cy) == (330.0, 250.0)
    # half the size: focal halves, the centre pixel of 640 × 480 (319.5, 239.5) is the centre of 320 × 240
    half = read_intrinsics(calib, 320, 240)
    assert (half.fx, half.fy, half.cx, half.cy) == (300.0, 305.0, 159.5, 119.5)
    # a point projects to the same relative place: (x + 0.5) / width before and after
    x = np.array([0.1, -0.05, 1.0])
    for K, w in ((same, 640), (half, 320)):
        u = K.fx * x[0] / x[2] + K.cx
        assert (u + 0.5) / w == pytest.approx((600.0 * 0.1 + 319.5 + 0.5) / 640)
    f = tmp_path / "hd.yaml"
    f.write_text(yaml.safe_dump({**calib, "width": 1280, "height": 720}))
    with pytest.raises(ValueError, match=r"hd\.yaml: the intrinsics are of 1280x720 images but these are 640x480, "
                                         r"another aspect ratio"):
        read_intrinsics(f, 640, 480)
    f.write_text(yaml.safe_dump({"fx": 600.0, "fy": 610.0, "cx": 319.5, "cy": 239.5, "width": 1280}))
    with pytest.raises(ValueError, match=r"hd\.yaml: width is 1280 but the images are 640x480: give both width and height"):
        read_intrinsics(f, 640, 480)
    with pytest.raises(ValueError, match=r"intrinsics: height must be a positive number of pixels, got 0"):
        read_intrinsics({**calib, "height": 0}, 640, 480)


def test_a_bad_frame_midway_names_its_file(tmp_path):
    frames = _folder(tmp_path / "rgb", ["1.png", "2.png"])
    _folder(frames, ["3.png"], size=(30, 40))  # another resolution
    (frames / "4.png").write_bytes(b"not a png")
    seq = VideoSequence(frames, K_YAML)
    it = iter(seq)
    assert [next(it).im_id for _ in range(2)] == [0, 1]
    with pytest.raises(ValueError, match=r"rgb/3\.png: .*"):
        next(it)
    with pytest.raises(ValueError, match=r"rgb/4\.png: cannot read this image"):
        seq._read_image(3)


def test_diagnostics_of_a_recentred_object_are_in_the_mesh_frame():
    from rbpf.evaluation import FrameRecord
    from rbpf.frame import Frame
    from rbpf.objects import pose_to_mesh_frame
    from rbpf.tracking import DiagnosticsRecorder, FrameResult

    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    t, c = np.array([0.05, -0.02, 0.6]), np.array([0.02, -0.01, 0.015])
    frame = Frame(np.zeros((24, 32, 3), np.uint8), Intrinsics(50, 50, 15.5, 11.5, 32, 24))
    rows = []
    for offset in (None, c):
        diag = DiagnosticsRecorder(offset)
        diag.on_frame(None, FrameResult(0, frame, None, None, None, FrameRecord(0, R, t), 0.01))
        rows.append(diag.rows[0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    mesh_t = pose_to_mesh_frame(T, c)[:3, 3]  # t - R c, by hand:
    assert mesh_t == pytest.approx(t - R @ c)
    assert [rows[0][k] for k in ("tx", "ty", "tz")] == pytest.approx(t, abs=1e-6)
    assert [rows[1][k] for k in ("tx", "ty", "tz")] == pytest.approx(mesh_t, abs=1e-6)
    assert [rows[1][k] for k in ("qw", "qx", "qy", "qz")] == [rows[0][k] for k in ("qw", "qx", "qy", "qz")]


def test_a_video_sequence_keeps_a_recentred_objects_offset(tmp_path):
    frames = _folder(tmp_path / "rgb", ["1.png"])
    assert VideoSequence(frames, K_YAML).origin_offset.tolist() == [0.0, 0.0, 0.0]
    assert VideoSequence(frames, K_YAML, origin_offset=[0.01, 0, 0]).origin_offset.tolist() == [0.01, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"VideoSequence origin_offset must be 3 finite numbers"):
        VideoSequence(frames, K_YAML, origin_offset=[0.01, 0])
