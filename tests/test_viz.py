import numpy as np
import pytest

from rbpf.rotations import EulerGrid
from rbpf.viz import (accuracy_curve, blend_render, draw_boxes, plot_auc_curves, plot_rotation_distribution,
                      tracking_overlay, write_animation)


def test_draw_boxes_puts_edges_on_the_box_pixels():
    img = np.zeros((20, 20, 3), np.uint8)
    out = draw_boxes(img, [(1.5, 2.5, 10.5, 12.5)], (255, 0, 0), 1)
    assert out[3, 2:11, 0].min() == 255  # top edge: row 3, columns 2..10
    assert out[7, 6, 0] == 0  # inside stays empty
    assert img.max() == 0  # input untouched


def test_blend_render_only_touches_the_object():
    img = np.full((10, 10, 3), 100, np.uint8)
    color = np.full((10, 10, 3), 200, np.uint8)
    depth = np.zeros((10, 10), np.float32)
    depth[2:8, 2:8] = 0.5
    out = blend_render(img, color, depth, alpha=0.5, outline=(0, 0, 0))
    assert out[5, 5, 0] == 150 and out[0, 0, 0] == 100


def test_accuracy_curve_counts_and_failures():
    x, y = accuracy_curve([0.0, 0.05, np.nan, 0.5], 0.1, n=11)
    assert y[0] == pytest.approx(0.25) and y[5] == pytest.approx(0.5) and y[-1] == pytest.approx(0.5)


def test_plots_and_animation_are_written(tmp_path):
    grid = EulerGrid(15)
    p = np.zeros(grid.size)
    p[1234] = 1.0
    path = plot_rotation_distribution(p, grid, tmp_path / "dist.png", gt_angles=(0.3, 0.2))
    assert path.stat().st_size > 5000
    assert plot_auc_curves({"a": [0.01, 0.02], "b": [0.05]}, tmp_path / "auc.png", aucs={"a": 80.0}).stat().st_size > 5000
    frames = [tracking_overlay(np.zeros((32, 32, 3), np.uint8), gt_box=(2, 2, 20, 20), particle_boxes=[(4, 4, 18, 18)],
                               text=str(i)) for i in range(3)]
    gif = write_animation(frames, tmp_path / "a.gif", fps=5)
    import imageio.v2 as imageio
    assert len(imageio.mimread(gif)) == 3
    with pytest.raises(ValueError, match="no frames"):
        write_animation([], tmp_path / "b.gif")


def test_video_stream_appears_only_when_finished_and_plays_back(tmp_path):
    import cv2

    from rbpf.viz import VideoStream

    stream = VideoStream(tmp_path / "overlay.mp4", fps=5)
    assert stream.close() is None and not (tmp_path / "overlay.mp4").exists()  # nothing written, no file
    stream = VideoStream(tmp_path / "overlay.mp4", fps=5)
    for i in range(7):
        stream.write(np.full((48, 64, 3), 30 * i, np.uint8))
    assert not (tmp_path / "overlay.mp4").exists()  # still partial
    with pytest.raises(ValueError, match="frame is 32x32"):
        stream.write(np.zeros((32, 32, 3), np.uint8))
    assert stream.close() == tmp_path / "overlay.mp4"
    cap, n = cv2.VideoCapture(str(tmp_path / "overlay.mp4")), 0
    while cap.read()[0]:
        n += 1
    assert n == 7 and not list(tmp_path.glob(".*partial*"))
    with pytest.raises(ValueError, match=".mp4"):
        VideoStream(tmp_path / "overlay.gif")
