import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from datamodules.backgrounds import BackgroundSource, folder_photos, packaged_photos
from datamodules.render_ae import AEPairStream, AugmentConfig, batch_augment
from rbpf.codebook import CanonicalView
from rbpf.objects import default_object

S = 64


@pytest.fixture(scope="module")
def stream():
    obj = default_object()
    return AEPairStream(obj, CanonicalView.for_object(obj, S), AugmentConfig(distractor_pool=8), {}, 4, seed=5)


@pytest.fixture(scope="module")
def samples(stream):
    pr, rng = stream.pair_renderer(0)
    out = []
    for _ in range(24):
        p = pr.sample_params(rng)
        inp, target = pr.render_pair(p)
        T = pr.target_pose(p)
        r = pr.renderer
        obj_in = r.render([(pr.obj, T)], p.input_intrinsics, depth_only=True).depth  # target alone, input camera
        occ = r.render([(pr.distractors[i], P) for i, P in zip(p.distractor_ids, p.distractor_poses)],
                       p.input_intrinsics, depth_only=True).depth
        obj_t = r.render([(pr.obj, T)], pr.view.intrinsics, depth_only=True).depth
        out.append((p, inp, target, obj_in, occ, obj_t))
    return pr, out


def _centroid(mask):
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def test_target_is_clean_and_input_differs(samples):
    _, out = samples
    for p, inp, target, _, _, obj_t in out:
        assert (target[obj_t == 0] == 0).all()  # black background, nothing but the object
        assert np.abs(inp.astype(int) - target.astype(int)).mean() > 5


def test_background_pixels_come_from_the_photo(samples):
    _, out = samples
    for p, inp, _, obj_in, occ, _ in out:
        empty = (obj_in == 0) & (occ == 0)
        assert empty.sum() > 100
        assert np.array_equal(inp[empty], p.background[empty])
        assert p.background.reshape(-1, 3).std(0).max() > 5  # a photo, not a flat colour


def test_occluders_cover_part_of_the_object_in_some_samples(samples):
    _, out = samples
    shares = []
    for _, _, _, obj_in, occ, _ in out:
        covered = (obj_in > 0) & (occ > 0) & (occ < obj_in)
        shares.append(covered.sum() / (obj_in > 0).sum())
    shares = np.array(shares)
    assert (shares > 0.02).sum() >= 3  # occluded in a share of samples
    assert (shares < 0.9).all() and (shares == 0).sum() >= 1  # never fully hidden, sometimes not at all


def test_jitter_moves_the_object_as_the_intrinsics_say(samples):
    _, out = samples
    c = (S - 1) / 2
    moved = []
    for p, _, _, obj_in, _, obj_t in out:
        ct, ci = _centroid(obj_t > 0), _centroid(obj_in > 0)
        expected = p.scale * (ct - c) + c - p.scale * np.array(p.shift)  # affine map of the crop
        assert np.abs(ci - expected).max() < 0.75
        assert abs(p.shift[0]) <= 5 * S / 128 and 0.975 <= p.scale <= 1.025
        moved.append(np.abs(ci - ct).max())
    assert max(moved) > 1.0


def test_batch_augment_changes_images_and_keeps_global_rng():
    aug = AugmentConfig(jitter_prob=1.0, noise_prob=1.0, blur_prob=0.0)
    x = torch.rand(4, 3, 16, 16) * 0.5 + 0.25
    state = torch.get_rng_state()
    y1, y2 = batch_augment(x, aug, 7), batch_augment(x, aug, 7)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(y1, y2) and (y1 - x).abs().mean() > 0.01
    assert y1.min() >= 0 and y1.max() <= 1


def test_streams_are_deterministic_and_distinct_per_rank_and_worker():
    obj = default_object()
    view = CanonicalView.for_object(obj, 32)
    aug = AugmentConfig(distractor_pool=3)
    make = lambda seed, rank: AEPairStream(obj, view, aug, {}, 2, seed=seed, rank=rank, n_batches=2)
    a, b, c = (list(make(*args)) for args in ((1, 0), (1, 0), (1, 1)))
    assert len(a) == 2 and a[0][0].shape == (2, 3, 32, 32) and a[0][1].dtype == torch.float32
    assert torch.equal(a[0][0], b[0][0]) and torch.equal(a[1][1], b[1][1])
    assert not torch.equal(a[0][1], c[0][1])
    # A DataLoader worker process (own renderer, created lazily there) yields the same stream as in-process
    # worker 0. Spawned: a worker forked from a process that already holds a GL context hangs.
    batches = list(DataLoader(make(1, 0), batch_size=None, num_workers=1, multiprocessing_context="spawn"))
    assert len(batches) == 2 and torch.equal(batches[1][0], a[1][0])


def test_background_sources(tmp_path):
    photos = packaged_photos()
    assert len(photos) >= 15 and all(p.dtype == np.uint8 and p.ndim == 3 and p.shape[2] == 3 for p in photos)
    src = BackgroundSource(photos)
    rng = np.random.default_rng(0)
    crops = [src.sample(rng, 48) for _ in range(4)]
    assert all(c.shape == (48, 48, 3) for c in crops) and not np.array_equal(crops[0], crops[1])
    with pytest.raises(FileNotFoundError, match="holds no images"):
        folder_photos(tmp_path)
    import imageio.v3 as iio

    iio.imwrite(tmp_path / "a.png", np.full((20, 30), 128, np.uint8))
    (one,) = folder_photos(tmp_path)
    assert one.shape == (20, 30, 3)
    with pytest.raises(FileNotFoundError, match="not found"):
        folder_photos(tmp_path / "missing")
