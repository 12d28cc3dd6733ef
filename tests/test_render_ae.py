import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from datamodules.backgrounds import BackgroundSource, folder_photos, packaged_photos
from datamodules.ae_stream import AEPairStream, AugmentConfig, RingPool, Sprites, batch_augment, fresh_batch
from rbpf.codebook import CanonicalView
from rbpf.objects import default_object

S = 64


@pytest.fixture(scope="module")
def composed():
    obj = default_object()
    stream = AEPairStream(obj, CanonicalView.for_object(obj, S), AugmentConfig(distractor_pool=8), {}, 4, seed=5)
    pr, rng = stream.pair_renderer(0)
    batch = fresh_batch(pr, rng, 24)
    # The object alone in the canonical (target) camera, to check the target and the jitter geometry.
    T = np.tile(np.eye(4), (24, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = batch.rotation.numpy(), pr.view.t0
    target_depth = pr.renderer.render_many(obj, T, pr.view.intrinsics, depth_only=True).depth
    return batch, target_depth


def _centroid(mask):
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def test_target_is_clean_and_input_differs(composed):
    batch, target_depth = composed
    assert batch.input.shape == batch.target.shape == (24, 3, S, S)
    for b in range(24):
        target = batch.target[b].permute(1, 2, 0).numpy()
        assert (target[target_depth[b] == 0] == 0).all() and target[target_depth[b] > 0].max() > 0
        assert (batch.input[b] - batch.target[b]).abs().mean() > 5 / 255


def test_background_pixels_come_from_the_photo(composed):
    batch, _ = composed
    for b in range(24):
        empty = ~batch.object_mask[b] & ~batch.occluder_mask[b]
        assert empty.sum() > 100
        assert torch.equal(batch.composite[b][:, empty], batch.background[b][:, empty])
        assert batch.background[b].flatten(1).std(1).max() > 5 / 255  # a photo, not a flat colour
        obj = batch.object_mask[b] & ~batch.occluder_mask[b]
        assert not torch.equal(batch.composite[b][:, obj], batch.background[b][:, obj])


def test_occluders_cover_part_of_the_object_in_some_samples(composed):
    batch, _ = composed
    covered = (batch.object_mask & batch.occluder_mask).flatten(1).sum(1)
    shares = (covered / batch.object_mask.flatten(1).sum(1)).numpy()
    assert (shares > 0.02).sum() >= 3  # occluded in a share of samples
    assert (shares < 0.9).all() and (shares == 0).sum() >= 1  # never fully hidden, sometimes not at all


def test_jitter_moves_the_object_as_the_intrinsics_say(composed):
    batch, target_depth = composed
    c = (S - 1) / 2
    moved = []
    for b in range(24):
        shift, scale = batch.shift[b].numpy(), float(batch.scale[b])
        ct, ci = _centroid(target_depth[b] > 0), _centroid(batch.object_mask[b].numpy())
        expected = scale * (ct - c) + c - scale * shift  # affine map of the crop
        assert np.abs(ci - expected).max() < 0.75
        assert np.abs(shift).max() <= 5 * S / 128 and 0.975 <= scale <= 1.025
        moved.append(np.abs(ci - ct).max())
    assert max(moved) > 1.0


def test_reshift_moves_each_pooled_view_anew_as_its_recorded_shift_says():
    """``reshift``: a rendered view is translated by whole pixels at every composition; the recorded shift stays
    the crop's (the object's centroid obeys the same affine map as a rendered shift) and changes between two
    compositions of the same views."""
    from datamodules.ae_stream import compose

    obj = default_object()
    aug = AugmentConfig(distractor_pool=8, reshift=True, n_distractors=0)
    pr, rng = AEPairStream(obj, CanonicalView.for_object(obj, S), aug, None, 4, seed=5).pair_renderer(0)
    views = pr.render_views(rng, 12)
    T = np.tile(np.eye(4), (12, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = views.rotation, pr.view.t0
    target_depth = pr.renderer.render_many(obj, T, pr.view.intrinsics, depth_only=True).depth
    c, shift_max = (S - 1) / 2, 5 * S / 128
    first, second = (compose(views, pr.render_sprites(rng, 0), None, aug, np.random.default_rng(k)) for k in (1, 2))
    for batch in (first, second):
        for b in range(12):
            shift, scale = batch.shift[b].numpy(), float(views.scale[b])
            ct, ci = _centroid(target_depth[b] > 0), _centroid(batch.object_mask[b].numpy())
            assert np.abs(ci - (scale * (ct - c) + c - scale * shift)).max() < 0.75
            assert np.abs(shift).max() <= shift_max + 0.5
    assert (first.shift - second.shift).abs().max() >= 1.0
    assert not torch.equal(first.object_mask, second.object_mask)


def test_batch_augment_changes_images_and_keeps_global_rng():
    aug = AugmentConfig(jitter_prob=1.0, noise_prob=1.0, blur_prob=1.0)
    x = torch.rand(4, 3, 16, 16) * 0.5 + 0.25
    state = torch.get_rng_state()
    y1, y2 = batch_augment(x, aug, 7), batch_augment(x, aug, 7)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(y1, y2) and (y1 - x).abs().mean() > 0.01 and not torch.equal(y1, batch_augment(x, aug, 8))
    assert y1.min() >= 0 and y1.max() <= 1
    # All probabilities zero: the identity.
    off = AugmentConfig(jitter_prob=0.0, noise_prob=0.0, blur_prob=0.0)
    assert torch.equal(batch_augment(x, off, 7), x)
    # Hue rotation about the grey axis leaves grey pixels grey; saturation 0 keeps them too.
    grey = torch.full((2, 3, 4, 4), 0.5)
    only_hue = AugmentConfig(brightness=0, contrast=0, saturation=0, hue=0.5, jitter_prob=1, noise_prob=0, blur_prob=0)
    assert torch.allclose(batch_augment(grey, only_hue, 3), grey, atol=1e-5)


def test_blur_keeps_constants_and_smooths_noise():
    only_blur = AugmentConfig(jitter_prob=0.0, noise_prob=0.0, blur_prob=1.0, blur_sigma=(1.0, 1.0))
    flat = torch.full((1, 3, 9, 9), 0.3)
    assert torch.allclose(batch_augment(flat, only_blur, 0), flat, atol=1e-6)
    noise = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    out = batch_augment(noise, only_blur, 0)
    assert out.std() < 0.6 * noise.std() and abs(float(out.mean() - noise.mean())) < 0.01

def test_ring_pool_replaces_the_oldest_and_draws_distinct():
    items = Sprites(np.arange(5)[:, None, None, None] * np.ones((5, 2, 2, 3), np.uint8), np.zeros((5, 2, 2), bool))
    pool = RingPool(items)
    new = Sprites(np.full((3, 2, 2, 3), 9, np.uint8), np.ones((3, 2, 2), bool))
    pool.refresh(new)
    pool.refresh(Sprites(np.full((3, 2, 2, 3), 7, np.uint8), np.ones((3, 2, 2), bool)))
    assert pool.items.image[:, 0, 0, 0].tolist() == [7, 9, 9, 7, 7] and pool.next == 1
    drawn = pool.draw(np.random.default_rng(0), 5)
    assert sorted(drawn.image[:, 0, 0, 0].tolist()) == [7, 7, 7, 9, 9]


def test_pooled_stream_recomposes_every_batch():
    obj = default_object()
    view = CanonicalView.for_object(obj, 32)
    aug = AugmentConfig(distractor_pool=3, sprite_pool=6, sprite_refresh=2)
    it = AEPairStream(obj, view, aug, {}, 4, seed=2, pool_size=4, pool_refresh=1).batches()
    a, b = next(it), next(it)
    # pool_size == batch: the second batch shows 3 of the first batch's 4 renders, composed anew.
    same = [any(torch.equal(r, q) for q in a.rotation) for r in b.rotation]
    assert sum(same) == 3
    assert not torch.equal(a.input, b.input)
    with pytest.raises(ValueError, match="data.pool_size"):
        AEPairStream(obj, view, aug, {}, 4, seed=2, pool_size=2, pool_refresh=1)
    with pytest.raises(ValueError, match="sprite_refresh"):
        AugmentConfig(sprite_pool=4, sprite_refresh=5)


def test_streams_are_deterministic_and_distinct_per_rank_and_worker():
    obj = default_object()
    view = CanonicalView.for_object(obj, 32)
    aug = AugmentConfig(distractor_pool=3, sprite_pool=8, sprite_refresh=2)
    make = lambda seed, rank: AEPairStream(obj, view, aug, {}, 2, seed=seed, rank=rank, n_batches=2, pool_size=6,
                                           pool_refresh=2)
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
        folder_photos(tmp_path, cache=tmp_path / "cache")
    import imageio.v3 as iio

    iio.imwrite(tmp_path / "a.png", np.full((20, 30), 128, np.uint8))
    (one,) = folder_photos(tmp_path, cache=tmp_path / "cache")
    assert one.shape == (20, 30, 3)
    with pytest.raises(FileNotFoundError, match="not found"):
        folder_photos(tmp_path / "missing", cache=tmp_path / "cache")
