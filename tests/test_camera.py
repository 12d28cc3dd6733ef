import math

import pytest
import torch

from rbpf.camera import (
    Intrinsics,
    backproject,
    box_centre_and_size,
    depth_from_box_size,
    project,
    roi_boxes,
    roi_side,
)

K640 = Intrinsics(500.0, 520.0, 320.0, 240.0, 640, 480)


def test_project_hand_values():
    K = K640.tensor(torch.float64)
    uv = project(torch.tensor([[0.1, -0.2, 2.0]], dtype=torch.float64), K)
    torch.testing.assert_close(uv, torch.tensor([[500 * 0.05 + 320, 520 * -0.1 + 240]], dtype=torch.float64))


def test_backproject_round_trip():
    K = K640.tensor(torch.float64)
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(100, 3, generator=g, dtype=torch.float64) - 0.5
    pts[:, 2] = pts[:, 2].abs() + 0.3
    torch.testing.assert_close(backproject(project(pts, K), pts[:, 2], K), pts)


def test_crop_of_full_image_is_identity():
    full = K640.crop((-0.5, -0.5, 639.5, 479.5), 640, 480)
    assert full == K640


def test_crop_maps_points_like_resampling():
    # a point at the centre of a box lands at the centre of the resampled RoI; the box corner at its corner
    box = (100.0, 50.0, 228.0, 178.0)  # 128 px square
    K = K640.crop(box, 64)
    assert (K.width, K.height) == (64, 64)
    assert K.fx == pytest.approx(250.0) and K.fy == pytest.approx(260.0)
    Kt = K.tensor(torch.float64)
    Kfull = K640.tensor(torch.float64)
    p = backproject(torch.tensor([[164.0, 114.0]], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64), Kfull)
    torch.testing.assert_close(project(p, Kt), torch.tensor([[31.5, 31.5]], dtype=torch.float64))  # centre of 64 px
    corner = backproject(torch.tensor([[100.0, 50.0]], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64), Kfull)
    torch.testing.assert_close(project(corner, Kt), torch.tensor([[-0.5, -0.5]], dtype=torch.float64))


def test_roi_side_and_depth_from_box_are_inverse():
    z = torch.tensor([0.25, 0.5, 1.0])
    side = roi_side(z, z0=0.5, side0=128, f=1000.0, f0=250.0)
    torch.testing.assert_close(side, torch.tensor([1024.0, 512.0, 256.0]))
    torch.testing.assert_close(depth_from_box_size(side, z0=0.5, size0=128, f=1000.0, f0=250.0), z)


def test_roi_boxes_centre_on_projection():
    K = K640.tensor(torch.float64)
    t = torch.tensor([[0.0, 0.0, 1.0], [0.1, 0.05, 0.5]], dtype=torch.float64)
    boxes = roi_boxes(t, K, z0=0.5, side0=128, f0=255.0)
    centre, size = box_centre_and_size(boxes)
    torch.testing.assert_close(centre, project(t, K))
    torch.testing.assert_close(size, 128 * 0.5 / t[:, 2] * 510 / 255)


def test_bad_intrinsics_name_the_field():
    with pytest.raises(ValueError, match="fx"):
        Intrinsics(0.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ValueError, match="3x3"):
        Intrinsics.from_matrix([[1, 0], [0, 1]], 10, 10)
    with pytest.raises(ValueError, match="x1 > x0"):
        K640.crop((10, 10, 5, 20), 32)


def test_box_ious_hand_values_and_agree_with_box_iou():
    from rbpf.camera import box_iou, box_ious

    a = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 5.0, 5.0]])
    b = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0], [5.0, 5.0, 5.0, 5.0]])
    iou = box_ious(a, b)
    assert iou.tolist() == pytest.approx([1.0, 50 / 150, 0.0, 0.0])  # same, half overlap, apart, both empty
    g = torch.Generator().manual_seed(0)
    lo = torch.rand(64, 2, generator=g) * 50
    boxes = torch.cat((lo, lo + 1 + torch.rand(64, 2, generator=g) * 30), 1)
    ref = torch.tensor([20.0, 15.0, 45.0, 50.0])
    assert box_ious(boxes, ref.expand_as(boxes)).tolist() == pytest.approx([box_iou(x, ref) for x in boxes], abs=1e-6)
