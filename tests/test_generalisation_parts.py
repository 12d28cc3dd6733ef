"""The parts that make the encoder generalise and tell when it does not: background families and their
train / held-out split, clutter and re-textured sprites, the code-consistency loss, codebook spread, and the
per-object failure-threshold calibration."""

import math

import numpy as np
import pytest
import torch

from datamodules.backgrounds import (FAMILIES, HELDOUT_FAMILIES, HELDOUT_PHOTOS, TRAIN_FAMILIES, BackgroundSource,
                                     packaged_photos, procedural_background)
from rbpf.autoencoder import code_consistency_loss
from rbpf.codebook import calibrate_lost_threshold, codebook_spread, collapse_warning


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_every_family_is_deterministic_varied_and_sized(family):
    a = procedural_background(np.random.default_rng(3), family, 48, 80)
    b = procedural_background(np.random.default_rng(3), family, 48, 80)
    c = procedural_background(np.random.default_rng(4), family, 48, 80)
    assert a.shape == (48, 80, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.astype(float).std() > 1.0  # not a flat image


def test_training_never_sees_the_heldout_backgrounds():
    assert not set(TRAIN_FAMILIES) & set(HELDOUT_FAMILIES)
    assert set(TRAIN_FAMILIES) | set(HELDOUT_FAMILIES) == set(FAMILIES)
    train, held = packaged_photos("train"), packaged_photos("heldout")
    assert len(held) == len(HELDOUT_PHOTOS) and len(train) >= 10
    train_sigs = {(p.shape, p[::37, ::41].tobytes()) for p in train}
    assert not any((p.shape, p[::37, ::41].tobytes()) in train_sigs for p in held)
    # the default training source draws from the training split and training families only
    src = BackgroundSource.from_config(photos="train", families=TRAIN_FAMILIES, procedural_prob=0.5)
    assert src.families == TRAIN_FAMILIES and len(src.photos) == len(train)
    assert BackgroundSource.heldout().families == HELDOUT_FAMILIES


def test_background_source_errors_name_the_field():
    with pytest.raises(ValueError, match="backgrounds.families"):
        BackgroundSource([], families=("wood",), procedural_prob=1.0)
    with pytest.raises(ValueError, match="procedural_prob"):
        BackgroundSource([], families=("noise",), procedural_prob=1.5)
    with pytest.raises(ValueError, match="at least one photo"):
        BackgroundSource([], families=("noise",), procedural_prob=0.5)
    with pytest.raises(ValueError, match="photo split"):
        packaged_photos("test")
    img = BackgroundSource([], families=("noise",), procedural_prob=1.0).sample(np.random.default_rng(0), 32, 48)
    assert img.shape == (32, 48, 3)


def test_code_consistency_loss_known_values():
    B, D = 8, 16
    targets = torch.rand(B, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    anchors = torch.eye(B, D)  # orthogonal clean codes
    # codes equal to their anchors: logits 1/τ on the diagonal, 0 elsewhere
    tau = 0.1
    expect = -math.log(math.exp(1 / tau) / (math.exp(1 / tau) + (B - 1)))
    assert float(code_consistency_loss(anchors * 3.0, anchors, targets, tau)) == pytest.approx(expect, abs=1e-5)
    # codes that carry no information (all the same): log B
    same = torch.ones(B, D)
    assert float(code_consistency_loss(same, same, targets, tau)) == pytest.approx(math.log(B), rel=1e-5)
    # identical targets are not negatives of each other: a batch of one repeated view costs nothing
    dup = targets[:1].expand(B, -1, -1, -1)
    assert float(code_consistency_loss(same, same, dup, tau)) == pytest.approx(0.0, abs=1e-6)


def test_zoomed_hard_negative_enters_the_forward_direction_only():
    from rbpf.autoencoder import zoom_images

    B, D, tau = 8, 16, 0.1
    targets = torch.rand(B, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    anchors = torch.eye(B, D)
    # a hard negative as close as the positive: the forward term becomes log(2 + (B-1) e^{-1/τ})
    fwd = math.log(2 + (B - 1) * math.exp(-1 / tau))
    bwd = math.log(1 + (B - 1) * math.exp(-1 / tau))
    got = float(code_consistency_loss(anchors, anchors, targets, tau, hard_negatives=anchors))
    assert got == pytest.approx(0.5 * (fwd + bwd), abs=1e-5)
    # zoom: factor 1 is the identity, factor 2 doubles the extent of a centred square
    x = torch.zeros(1, 1, 16, 16)
    x[..., 6:10, 6:10] = 1.0
    assert torch.allclose(zoom_images(x, torch.tensor([1.0])), x, atol=1e-6)
    assert int((zoom_images(x, torch.tensor([2.0])) > 0.5).sum()) == 64


def test_queued_codes_are_extra_negatives_of_the_forward_direction_except_same_looking_views():
    from rbpf.autoencoder import view_thumbnails

    B, D, Q, tau = 4, 16, 3, 0.1
    targets = torch.rand(B, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    anchors = torch.eye(B, D)
    queue = torch.eye(D)[B:B + Q] * 2.0  # orthogonal to every code: logit 0 each
    others = torch.rand(Q, 3, 32, 32, generator=torch.Generator().manual_seed(1)) ** 6
    thumbs = view_thumbnails(others)
    e = math.exp(-1 / tau)
    fwd, bwd = math.log(1 + (B - 1 + Q) * e), math.log(1 + (B - 1) * e)
    got = float(code_consistency_loss(anchors, anchors, targets, tau, queue_codes=queue, queue_thumbs=thumbs))
    assert got == pytest.approx(0.5 * (fwd + bwd), abs=1e-5)
    # a queued view that looks like input 0's own view is no negative of input 0 (only of the three others)
    thumbs[0] = view_thumbnails(targets[:1])[0]
    fwd0 = math.log(1 + (B - 1 + Q - 1) * e)
    got = float(code_consistency_loss(anchors, anchors, targets, tau, queue_codes=queue, queue_thumbs=thumbs))
    assert got == pytest.approx(0.5 * ((fwd0 + (B - 1) * fwd) / B + bwd), abs=1e-5)
    # an empty queue changes nothing; a queue without its thumbnails is refused
    base = float(code_consistency_loss(anchors, anchors, targets, tau))
    assert float(code_consistency_loss(anchors, anchors, targets, tau, queue_codes=queue[:0],
                                       queue_thumbs=thumbs[:0])) == pytest.approx(base)
    with pytest.raises(ValueError, match="queue_thumbs"):
        code_consistency_loss(anchors, anchors, targets, tau, queue_codes=queue)


def test_the_code_queue_keeps_the_newest_codes_and_survives_a_checkpoint():
    from trainers.autoencoder import AAEModule

    model = {"input_size": 16, "channels": [4, 4, 4, 4], "code_dim": 8, "norm": "batch"}
    m = AAEModule(model, topk=10, code_weight=0.2, code_queue=5)
    inp, target = torch.rand(3, 3, 16, 16), torch.rand(3, 3, 16, 16)
    m.train()
    assert m._queued() is None
    m.losses(inp, target)
    assert len(m._queued()[0]) == 3
    for _ in range(2):  # 3 + 3 + 3 = 9 codes through a ring of 5: the last 5 stay, the next goes to slot 9 % 5
        m.losses(inp, target)
    q_codes, _ = m._queued()
    assert len(q_codes) == 5 and m._queue["next"] == 4 and m._queue["full"]
    with torch.no_grad():
        m.eval()
        m.losses(inp, target)  # validation enqueues nothing
    assert m._queue["next"] == 4
    ckpt = {}
    m.on_save_checkpoint(ckpt)
    other = AAEModule(model, topk=10, code_weight=0.2, code_queue=5)
    other.on_load_checkpoint(ckpt)
    assert torch.equal(other._queued()[0], q_codes) and other._queue["next"] == 4
    with pytest.raises(ValueError, match="code_queue"):
        AAEModule(model, topk=10, code_queue=5)  # no code loss to feed


def test_the_momentum_encoder_moves_once_per_optimiser_step_with_gradient_accumulation():
    """Lightning steps the optimiser every 2 batches and at each epoch's end: with 3 batches an epoch and
    ``accumulate_grad_batches=2`` that is after batches 1 and 2 of every epoch, so 4 steps take 2 epochs; a count
    of batches (``(batch_idx + 1) % 2``) would move the copy only twice."""
    import lightning
    from torch.utils.data import DataLoader, TensorDataset

    from trainers.autoencoder import AAEModule

    model = {"input_size": 16, "channels": [4, 4, 4, 4], "code_dim": 8, "norm": "batch"}
    m = AAEModule(model, topk=10, code_weight=0.2, code_queue=4, code_momentum=0.75, image_every=0,
                  channels_last=False)
    moves = []
    update = m._momentum_update
    m._momentum_update = lambda: (moves.append(m.trainer.global_step), update())[1]
    g = torch.Generator().manual_seed(0)
    data = TensorDataset(torch.rand(6, 3, 16, 16, generator=g), torch.rand(6, 3, 16, 16, generator=g))
    trainer = lightning.Trainer(max_steps=4, accumulate_grad_batches=2, accelerator="cpu", logger=False,
                                enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(m, DataLoader(data, batch_size=2))
    assert trainer.global_step == 4 and len(moves) == 4


def test_the_momentum_encoder_follows_the_trained_one_and_fills_the_queue():
    from trainers.autoencoder import AAEModule

    model = {"input_size": 16, "channels": [4, 4, 4, 4], "code_dim": 8, "norm": "batch"}
    with pytest.raises(ValueError, match="code_momentum"):
        AAEModule(model, topk=10, code_weight=0.2, code_momentum=0.9)  # no queue to fill
    with pytest.raises(ValueError, match="code_momentum"):
        AAEModule(model, topk=10, code_weight=0.2, code_queue=4, code_momentum=1.0)
    assert AAEModule(model, topk=10, code_weight=0.2, code_queue=4).key_model is None
    m = AAEModule(model, topk=10, code_weight=0.2, code_queue=4, code_momentum=0.75)
    assert not any(p.requires_grad for p in m.key_model.parameters())
    optimised = {id(p) for g in m.configure_optimizers()["optimizer"].param_groups for p in g["params"]}
    assert not optimised & {id(p) for p in m.key_model.parameters()}
    k0 = [p.clone() for p in m.key_model.parameters()]
    with torch.no_grad():
        for p in m.model.parameters():
            p.add_(1.0)
    m._momentum_update()
    for k, before, q in zip(m.key_model.parameters(), k0, m.model.parameters()):  # 0.75 w_k + 0.25 w
        assert torch.allclose(k, 0.75 * before + 0.25 * q)
    m.train()
    target = torch.rand(3, 3, 16, 16)
    inp = torch.rand(3, 3, 16, 16)
    m.losses(inp, target)
    keys = m._queued()[0]
    both = m.key_model.encode(torch.cat((inp, target))).float()[3:]  # with the inputs: one BatchNorm batch
    assert torch.allclose(keys, both, atol=1e-5)
    assert not torch.allclose(keys, m.key_model.encode(target).float(), atol=1e-3)  # not the clean views alone
    assert not torch.allclose(keys, m.model.encode(torch.cat((inp, target))).float()[3:], atol=1e-3)  # nor trained
    # a checkpoint of the other setting loads (explicit ckpt_path): the copy starts from the trained weights
    plain = AAEModule(model, topk=10, code_weight=0.2, code_queue=4)
    ckpt = {"state_dict": {"model." + k: v for k, v in plain.model.state_dict().items()}}
    m.on_load_checkpoint(ckpt)
    m.load_state_dict(ckpt["state_dict"])
    assert torch.equal(m.key_model.encoder_fc.weight, plain.model.encoder_fc.weight)
    ckpt = {"state_dict": dict(m.state_dict())}
    plain.on_load_checkpoint(ckpt)
    plain.load_state_dict(ckpt["state_dict"])
    # with the hard crops (the cpu preset's) the keys come from the whole batch the anchors were encoded in:
    # inputs, clean views, zoomed views, zoomed inputs and wrong-scale crops, one BatchNorm batch
    hard = AAEModule(model, topk=10, code_weight=0.2, code_queue=4, code_momentum=0.75, code_zoom=(0.1, 0.2),
                     code_zoom_input=True, code_wrong_scale=(0.1, 0.4), code_hard_share=0.5).train()
    with torch.no_grad():  # the trained encoder moved on from its copy
        for w in hard.model.parameters():
            w.add_(0.05 * torch.randn(w.shape, generator=torch.Generator().manual_seed(w.numel())))
    seen = []
    encode = hard.model.encode
    hard.model.encode = lambda x: (seen.append(x), encode(x))[1]
    _, _, loss = hard.losses(inp, target)
    (batch,) = seen
    assert len(batch) == 3 + 3 + 3 * 2  # B inputs, B clean views, 3 hard crops of the first round(0.5 · 3) = 2
    keys = hard._queued()[0]
    with torch.no_grad():
        key_codes, codes = hard.key_model.encode(batch).float(), encode(batch).float()
    assert torch.allclose(keys, key_codes[3:6], atol=1e-5)
    assert not torch.allclose(keys, hard.key_model.encode(torch.cat((inp, target))).float()[3:], atol=1e-3)
    # MoCo's forward direction: the copy's clean and zoomed views; the backward direction: the trained encoder's
    expected = code_consistency_loss(codes[:3], codes[3:6], target, hard.code_temperature,
                                     hard_negatives=key_codes[6:8], hard_queries=codes[8:10],
                                     negative_queries=codes[10:12], forward_anchors=key_codes[3:6])
    assert float(loss) == pytest.approx(float(expected), abs=1e-5)
    mixed = code_consistency_loss(codes[:3], codes[3:6], target, hard.code_temperature, hard_negatives=codes[6:8],
                                  hard_queries=codes[8:10], negative_queries=codes[10:12])
    assert float(loss) != pytest.approx(float(mixed), abs=1e-3)
    # without the zoomed views (wrong-scale crops only) the forward direction has no hard negative, from either
    seen.clear()
    wide = AAEModule(model, topk=10, code_weight=0.2, code_queue=4, code_momentum=0.75, code_wrong_scale=(0.1, 0.4),
                     code_hard_share=0.5).train()
    wide.load_state_dict(hard.state_dict(), strict=False)
    wide.model.encode = lambda x: (seen.append(x), encode(x))[1]
    _, _, loss = wide.losses(inp, target)
    (batch,) = seen
    assert len(batch) == 3 + 3 + 2
    with torch.no_grad():
        key_codes, codes = wide.key_model.encode(batch).float(), encode(batch).float()
    expected = code_consistency_loss(codes[:3], codes[3:6], target, wide.code_temperature,
                                     negative_queries=codes[6:8], forward_anchors=key_codes[3:6])
    assert float(loss) == pytest.approx(float(expected), abs=1e-5)
    # validation: the trained encoder alone, the copy not run
    called = []
    wide.key_model.encode = lambda x: called.append(x)
    wide.eval()
    with torch.no_grad():
        wide.losses(inp, target)
    assert not called


def test_forward_anchors_replace_the_anchors_in_the_forward_direction_only():
    """Two orthogonal views, inputs on their own view's code: the backward direction (views → inputs, the
    anchors) is right, log(1 + e^{-1/τ}) per view; forward anchors that swap the views make the forward
    direction wrong, log(1 + e^{1/τ}) per input."""
    tau = 0.1
    codes = torch.eye(2)
    targets = torch.rand(2, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    got = float(code_consistency_loss(codes, codes, targets, tau, forward_anchors=codes.flip(0)))
    assert got == pytest.approx(0.5 * (math.log(1 + math.exp(1 / tau)) + math.log(1 + math.exp(-1 / tau))), rel=1e-6)
    assert float(code_consistency_loss(codes, codes, targets, tau, forward_anchors=codes)) == pytest.approx(
        float(code_consistency_loss(codes, codes, targets, tau)))
    # the same-view mask holds in the forward direction too: two identical targets are no negatives of each other,
    # so each softmax keeps its positive alone and the loss is 0 (without the mask: the value above)
    twins = targets[:1].expand(2, -1, -1, -1)
    assert float(code_consistency_loss(codes, codes, twins, tau, forward_anchors=codes.flip(0))) == pytest.approx(
        0.0, abs=1e-6)
    with pytest.raises(ValueError, match="forward_anchors"):
        code_consistency_loss(codes, codes, targets, tau, forward_anchors=torch.eye(3))


def test_zoomed_out_queries_are_negatives_of_every_clean_view():
    B, D, tau = 8, 16, 0.1
    targets = torch.rand(B, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    anchors = torch.eye(B, D)
    e = math.exp(-1 / tau)
    # one negative query along clean view 0's code: view 0's backward term is log(2 + (B-1) e^{-1/τ}); the
    # other views see it at cosine 0: log(1 + B e^{-1/τ}); the forward direction is untouched
    fwd = math.log(1 + (B - 1) * e)
    bwd = (math.log(2 + (B - 1) * e) + (B - 1) * math.log(1 + B * e)) / B
    got = float(code_consistency_loss(anchors, anchors, targets, tau, negative_queries=anchors[:1] * 5.0))
    assert got == pytest.approx(0.5 * (fwd + bwd), abs=1e-5)
    with pytest.raises(ValueError, match="negative_queries"):
        code_consistency_loss(anchors, anchors, targets, tau, negative_queries=torch.randn(3, D + 1))


def test_zoom_out_shrinks_about_the_centre_over_the_surroundings():
    from rbpf.autoencoder import zoom_out_images

    g = torch.Generator().manual_seed(0)
    x, around = torch.rand(2, 3, 32, 32, generator=g), torch.rand(2, 3, 32, 32, generator=g)
    out = zoom_out_images(x, torch.tensor([1.0, 0.5]), around)
    assert torch.allclose(out[0], x[0], atol=1e-5)  # factor 1: the image itself
    # factor 0.5: the central 16² is the image at half size (bilinear at exactly 2:1 = a 2×2 mean), the
    # border the surroundings
    half = torch.nn.functional.avg_pool2d(x[1:2], 2)[0]
    assert torch.allclose(out[1, :, 9:23, 9:23], half[:, 1:15, 1:15], atol=1e-5)
    assert torch.allclose(out[1, :, :7, :], around[1, :, :7, :]) and torch.allclose(out[1, :, :, 25:], around[1, :, :, 25:])
    with pytest.raises(ValueError, match="factors in"):
        zoom_out_images(x, torch.tensor([1.0, 1.5]), around)
    with pytest.raises(ValueError, match="surroundings"):
        zoom_out_images(x, torch.tensor([1.0, 0.5]), around[:1])


def test_wrong_scale_shrinks_the_even_crops_over_their_neighbours_and_enlarges_the_odd_ones():
    from rbpf.autoencoder import wrong_scale_images, zoom_images, zoom_out_images

    x = torch.rand(5, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    out = wrong_scale_images(x, 0.1, 0.4, torch.Generator().manual_seed(1))
    s = 1.0 - (0.1 + 0.3 * torch.rand(5, generator=torch.Generator().manual_seed(1)))
    assert bool(((s > 0.6) & (s < 0.9)).all())
    for i in range(5):
        if i % 2 == 0:  # too near: smaller, over the next crop (the last one over the first)
            want = zoom_out_images(x[i:i + 1], s[i:i + 1], x[[(i + 1) % 5]])
        else:  # too far: larger, cut off
            want = zoom_images(x[i:i + 1], 1.0 / s[i:i + 1])
        assert torch.allclose(out[i:i + 1], want, atol=1e-6)


def test_the_wrong_scale_queries_train_and_their_option_is_checked():
    from trainers.autoencoder import AAEModule

    model = {"input_size": 16, "channels": [4, 4, 4, 4], "code_dim": 8, "norm": "batch"}
    inp, target = torch.rand(4, 3, 16, 16), torch.rand(4, 3, 16, 16)
    torch.manual_seed(0)
    plain = AAEModule(model, topk=10, code_weight=0.2)
    torch.manual_seed(0)
    wide = AAEModule(model, topk=10, code_weight=0.2, code_wrong_scale=[0.1, 0.4])
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), wide.state_dict().values()))
    plain.eval(), wide.eval()  # BatchNorm's running statistics: the extra crops change no other code
    with torch.no_grad():
        _, rec_p, code_p = plain.losses(inp, target)
        _, rec_w, code_w = wide.losses(inp, target)
    # four crops at a wrong scale, negatives of every clean view: the same reconstruction, a larger code loss
    assert torch.equal(rec_w, rec_p) and float(code_w) > float(code_p)
    wide.train()
    _, rec_w, code_w = wide.losses(inp, target)
    code_w.backward()
    assert torch.isfinite(code_w) and all(torch.isfinite(q.grad).all() for q in wide.parameters() if q.grad is not None)
    for bad in ([0.0, 0.4], [0.4, 0.1], [0.2, 1.0]):
        with pytest.raises(ValueError, match="code_wrong_scale"):
            AAEModule(model, topk=10, code_weight=0.2, code_wrong_scale=bad)
    with pytest.raises(ValueError, match="code_wrong_scale needs loss.code_weight"):
        AAEModule(model, topk=10, code_wrong_scale=[0.1, 0.4])


def test_hard_examples_for_the_first_inputs_only_enter_those_rows():
    B, H, D, tau = 8, 3, 16, 0.1
    targets = torch.rand(B, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    anchors = torch.eye(B, D)
    with_hard = math.log(2 + (B - 1) * math.exp(-1 / tau))  # a hard example as close as the positive
    without = math.log(1 + (B - 1) * math.exp(-1 / tau))
    rows = (H * with_hard + (B - H) * without) / B
    got = float(code_consistency_loss(anchors, anchors, targets, tau, hard_negatives=anchors[:H]))
    assert got == pytest.approx(0.5 * (rows + without), abs=1e-5)
    got = float(code_consistency_loss(anchors, anchors, targets, tau, hard_queries=anchors[:H]))
    assert got == pytest.approx(0.5 * (without + rows), abs=1e-5)
    for name in ("hard_negatives", "hard_queries"):
        with pytest.raises(ValueError, match=name):
            code_consistency_loss(anchors, anchors, targets, tau, **{name: torch.eye(B + 1, D)})


def test_a_share_of_the_batch_gets_the_hard_crops():
    from trainers.autoencoder import AAEModule

    model = {"input_size": 16, "channels": [4, 4, 4, 4], "code_dim": 8, "norm": "batch"}
    inp, target = torch.rand(8, 3, 16, 16), torch.rand(8, 3, 16, 16)
    hard = dict(code_weight=0.2, code_zoom=[0.08, 0.2], code_zoom_input=True, code_wrong_scale=[0.1, 0.4])
    for share, crops in ((1.0, 8 * 5), (0.5, 8 * 2 + 4 * 3), (0.01, 8 * 2 + 1 * 3)):
        m = AAEModule(model, topk=10, code_hard_share=share, **hard)
        seen = []
        m.model.encoder_conv.register_forward_hook(lambda mod, args, out: seen.append(len(args[0])))
        _, _, code = m.losses(inp, target)
        code.backward()
        assert seen == [crops] and torch.isfinite(code)
        assert all(torch.isfinite(q.grad).all() for q in m.parameters() if q.grad is not None)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="code_hard_share"):
            AAEModule(model, topk=10, code_hard_share=bad, **hard)


def test_code_consistency_loss_has_gradients_and_checks_shapes():
    codes = torch.randn(6, 8, requires_grad=True)
    loss = code_consistency_loss(codes, torch.randn(6, 8), torch.rand(6, 3, 4, 4))
    loss.backward()
    assert torch.isfinite(codes.grad).all() and codes.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="code_consistency_loss"):
        code_consistency_loss(torch.randn(6, 8), torch.randn(5, 8), torch.rand(6, 3, 4, 4))


def test_codebook_spread_and_collapse_warning():
    spread = codebook_spread(torch.eye(64))  # orthonormal codes: every pair has cosine 0
    assert spread["cosine_p01"] == pytest.approx(0.0) and spread["cosine_p99"] == pytest.approx(0.0)
    assert spread["mean_code_norm"] == pytest.approx(1 / 8)
    assert collapse_warning(spread) is None
    collapsed = torch.nn.functional.normalize(torch.ones(64, 8) + 0.01 * torch.randn(64, 8), dim=1)
    s = codebook_spread(collapsed)
    assert s["cosine_p01"] > 0.99 and s["mean_code_norm"] > 0.99
    assert "collapsed" in collapse_warning(s, "brick")


def test_lost_threshold_calibration_hand_computed():
    # separated: the threshold lies midway between the highest background and the lowest object score
    r = calibrate_lost_threshold([0.9, 0.95, 0.97], [0.5, 0.6, 0.7])
    assert r["lost_threshold"] == pytest.approx(0.8) and r["balanced_error"] == 0.0
    # overlapping: one object view (0.6) below two background crops; best balanced error 1/6 at 0.8
    r = calibrate_lost_threshold([0.6, 0.9, 0.95], [0.5, 0.65, 0.7])
    assert r["balanced_error"] == pytest.approx(1 / 6) and r["lost_threshold"] == pytest.approx(0.8)
    with pytest.raises(ValueError):
        calibrate_lost_threshold([], [0.5])


def test_compose_pastes_clutter_behind_and_retextures_sprites():
    from datamodules.ae_stream import AugmentConfig, RenderedViews, Sprites, compose

    S, B = 16, 2
    views = RenderedViews(np.tile(np.eye(3), (B, 1, 1)), np.zeros((B, 2)), np.ones(B),
                          np.full((B, S, S, 3), 200, np.uint8), np.zeros((B, S, S), bool),
                          np.zeros((B, S, S, 3), np.uint8))
    views.mask[:, 4:12, 4:12] = True  # the object in the middle
    sprites = Sprites(np.full((B * 2, S, S, 3), 90, np.uint8), np.ones((B * 2, S, S), bool))
    aug = AugmentConfig(n_distractors=0, n_clutter=2, clutter_prob=1.0, distractor_spread=0.0, jitter_prob=0.0,
                        noise_prob=0.0, blur_prob=0.0, background_prob=0.0)
    batch = compose(views, sprites, None, aug, np.random.default_rng(0))
    # the clutter covers the whole background but stays behind the object
    assert torch.allclose(batch.composite[:, :, 0, 0], torch.full((B, 3), 90 / 255))
    assert torch.allclose(batch.composite[:, :, 8, 8], torch.full((B, 3), 200 / 255))


def test_retextured_sprites_keep_their_silhouette_and_get_a_pattern():
    from datamodules.ae_stream import _retexture

    S = 16
    images = np.full((3, S, S, 3), 90, np.uint8)
    masks = np.zeros((3, S, S), bool)
    masks[:, 2:14, 2:14] = True
    before = images.copy()
    _retexture(images, masks, ("checker",), np.random.default_rng(0), 1.0)
    assert (images[~masks] == before[~masks]).all()  # outside the silhouette: untouched
    assert images[0][masks[0]].std() > 5  # inside: a pattern, no longer the flat sprite colour
    same = before.copy()
    _retexture(same, masks, ("checker",), np.random.default_rng(0), 0.0)
    assert (same == before).all()


def test_the_per_object_table_shows_the_depth_peak_and_skipped_objects():
    from trainers.generalisation import table

    row = {"object": "toy", "lookup_clean": 0.995, "lookup_augmented": 0.6, "lookup_heldout": 0.415,
           "spread_p01": -0.316, "lost_threshold": 0.578, "depth_peak": 0.85, "metric": "ADD",
           "single_frame_auc": 68.94, "rgb_auc": 73.9, "rgbd_auc": 83.5, "rgb_lost": 0.05, "rgbd_lost": None}
    lines = table([row, {"object": "drill", "skipped": "mesh missing"}]).splitlines()
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|") == lines[3].count("|") == 14  # 13 columns
    assert lines[2] == "| toy | 99.5 | 60.0 | 41.5 | -0.32 | 0.58 | 0.85 | ADD | 68.9 | 73.9 | 83.5 | 5.0 | – |"
    assert lines[3].startswith("| drill | skipped: mesh missing |")


def test_the_report_headings_name_the_encoders_lookup_threshold():
    from trainers.generalisation import _within

    assert _within([{"threshold_deg": 15.0}, {"threshold_deg": 15.0}]) == "15°"
    assert _within([{"threshold_deg": 15.0}, {"threshold_deg": 10.0}, {"skipped": "mesh missing"}]) == "10° / 15°"
    assert _within([{"skipped": "mesh missing"}]) == "the codebook's threshold"
    assert _within([{"threshold_deg": 15.0, "lookup_threshold_deg": 20.0}], "lookup_threshold_deg") == "20°"


def test_translate_images_moves_whole_pixels_and_fills_black():
    from trainers.generalisation import translate_images

    img = torch.arange(1, 17, dtype=torch.float32).view(1, 1, 4, 4).repeat(3, 1, 1, 1)
    out = translate_images(img, torch.tensor([1, 0, 9]), torch.tensor([0, -2, 0]))
    assert torch.equal(out[0, 0], torch.tensor([[0, 1, 2, 3], [0, 5, 6, 7], [0, 9, 10, 11], [0, 13, 14, 15.]]))
    assert torch.equal(out[1, 0], torch.tensor([[9, 10, 11, 12], [13, 14, 15, 16], [0, 0, 0, 0], [0, 0, 0, 0.]]))
    assert not out[2].any()  # moved out of the image entirely
    assert torch.equal(translate_images(img, torch.zeros(3, dtype=torch.long), torch.zeros(3, dtype=torch.long)), img)


def test_a_whole_pixel_translation_is_the_render_of_the_shifted_crop():
    """The shift profile's premise: over black, moving the centred render by (−dx, −dy) pixels is the image a
    crop moved by (dx, dy) shows."""
    from rbpf.codebook import CanonicalView, to_tensor_images
    from rbpf.objects import default_object
    from rbpf.render import Renderer
    from rbpf.rotations import euler_to_matrix
    from trainers.generalisation import translate_images

    obj, S = default_object(), 64
    view = CanonicalView.for_object(obj, S)
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(torch.tensor([0.7, -0.4, 2.0], dtype=torch.float64)).numpy()
    T[:3, 3] = view.t0
    r = Renderer(S, S)
    try:
        centred = to_tensor_images(r.render([(obj, T)], view.intrinsics).color[None])
        c, half = (S - 1) / 2, S / 2
        for dx, dy in ((3, 0), (0, -4), (2, 2)):
            box = (c + dx - half, c + dy - half, c + dx + half, c + dy + half)
            shifted = to_tensor_images(r.render([(obj, T)], view.intrinsics.crop(box, S)).color[None])
            moved = translate_images(centred, torch.tensor([-dx]), torch.tensor([-dy]))
            diff = (moved - shifted).abs()  # the rasteriser's rounding: a few levels on a few pixels
            assert diff.max() <= 4 / 255 + 1e-6 and float((diff > 1.5 / 255).float().mean()) < 0.01
            assert (moved - centred).abs().max() > 0.2  # the views differ: the comparison can fail
    finally:
        r.close()


def test_the_shift_profile_at_zero_is_the_plain_lookup():
    from rbpf.autoencoder import AutoEncoder
    from rbpf.codebook import CanonicalView, build_codebook, canonical_poses, lookup_accuracy, to_tensor_images
    from rbpf.objects import default_object
    from rbpf.render import Renderer
    from rbpf.rotations import EulerGrid
    from trainers.generalisation import shift_profile

    torch.manual_seed(0)
    obj, grid = default_object(), EulerGrid(45)
    view = CanonicalView.for_object(obj, 32)
    encoder = AutoEncoder(32, (8, 16, 16, 32), code_dim=16).eval()
    r = Renderer(32, 32)
    try:
        book = build_codebook(encoder, r, obj, grid, view, batch_size=64, progress=False)
        R = grid.matrices(torch.float64)[::211]  # grid views: the plain lookup finds their bins
        images = to_tensor_images(r.render_many(obj, canonical_poses(R.numpy(), view), view.intrinsics).color)
    finally:
        r.close()
    profile = shift_profile(encoder, book, images, R, 15.0, shifts=(0, 2, 40))
    assert list(profile) == ["0", "2", "40"]
    assert profile["0"] == lookup_accuracy(encoder, book, images, R, 15.0)["share_within"] == 1.0
    # 40 px moves every 32² view out of its crop: all black, one code, one bin for every view
    black = lookup_accuracy(encoder, book, torch.zeros_like(images), R, 15.0)["share_within"]
    assert profile["40"] == black < 1.0
