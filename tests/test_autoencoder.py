import pytest
import torch

from rbpf.autoencoder import AutoEncoder, load_autoencoder, save_autoencoder, topk_for_size, topk_l2_loss


def test_shapes_and_output_range():
    model = AutoEncoder(64, (8, 16, 16, 32), code_dim=12)
    x = torch.rand(3, 3, 64, 64)
    recon, code = model(x)
    assert recon.shape == (3, 3, 64, 64) and code.shape == (3, 12)
    assert recon.min() >= 0 and recon.max() <= 1
    assert torch.equal(model.encode(x), code)
    convs = [m for m in model.encoder_conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [8, 16, 16, 32]
    assert all(c.kernel_size == (5, 5) and c.stride == (2, 2) for c in convs)


def test_bad_configuration_and_input_are_rejected():
    with pytest.raises(ValueError, match="multiple of 16"):
        AutoEncoder(60)
    with pytest.raises(ValueError, match="4 positive widths"):
        AutoEncoder(64, (8, 16, 32))
    with pytest.raises(ValueError, match=r"\(B, 3, 64, 64\)"):
        AutoEncoder(64, (8, 8, 8, 8)).encode(torch.rand(1, 3, 32, 32))


def test_topk_loss_matches_hand_computation():
    # One image, 2 channels, 2x2 pixels. Per-pixel squared error summed over channels:
    # p00: 1^2 + 0^2 = 1, p01: 2^2 + 1^2 = 5, p10: 0, p11: 3^2 + 0 = 9.
    target = torch.zeros(1, 2, 2, 2)
    recon = torch.tensor([[[[1.0, 2.0], [0.0, 3.0]], [[0.0, 1.0], [0.0, 0.0]]]])
    assert topk_l2_loss(recon, target, 2).item() == pytest.approx((9 + 5) / 2)
    assert topk_l2_loss(recon, target, 3).item() == pytest.approx((9 + 5 + 1) / 3)
    assert topk_l2_loss(recon, target, 100).item() == pytest.approx((9 + 5 + 1 + 0) / 4)  # k clipped
    # Easiest pixels do not matter: changing p10 / p00 below the top-2 leaves the loss unchanged.
    easier = recon.clone()
    easier[0, 0, 1, 0] = 0.5
    easier[0, 0, 0, 0] = -1.5
    assert topk_l2_loss(easier, target, 2).item() == pytest.approx(7.0)
    # Batch average: a second image with all errors 4 → (7 + 4) / 2.
    batch_r = torch.cat((recon, torch.full((1, 2, 2, 2), 2.0 ** 0.5)))
    assert topk_l2_loss(batch_r, torch.zeros(2, 2, 2, 2), 2).item() == pytest.approx((7.0 + 4.0) / 2)


def test_topk_loss_rejects_bad_input():
    with pytest.raises(ValueError, match="equal"):
        topk_l2_loss(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 5), 2)
    with pytest.raises(ValueError, match="positive"):
        topk_l2_loss(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4), 0)


def test_topk_scales_with_pixel_count():
    assert topk_for_size(2000, 128) == 2000
    assert topk_for_size(2000, 64) == 500
    assert topk_for_size(1000, 64) == 250
    assert topk_for_size(1000, 256) == 4000


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(0)
    model = AutoEncoder(32, (4, 8, 8, 16), code_dim=6)
    path = save_autoencoder(model, tmp_path / "enc.pt", {"object": "x"})
    loaded = load_autoencoder(path)
    assert not loaded.training and loaded.hparams() == model.hparams()
    x = torch.rand(2, 3, 32, 32)
    assert torch.allclose(loaded.encode(x), model.encode(x))
    with pytest.raises(FileNotFoundError, match="not found"):
        load_autoencoder(tmp_path / "missing.pt")


def test_cosine_schedule_with_warmup_matches_hand_values():
    from trainers.autoencoder import AAEModule

    model = {"input_size": 32, "channels": [4, 8, 8, 16], "code_dim": 6}
    m = AAEModule(model, 10, lr=1e-3, schedule="cosine", warmup_steps=10, total_steps=110, min_lr_ratio=0.1)
    assert m.lr_factor(0) == pytest.approx(0.1) and m.lr_factor(9) == pytest.approx(1.0)
    assert m.lr_factor(10) == pytest.approx(1.0)
    assert m.lr_factor(60) == pytest.approx(0.1 + 0.9 * 0.5)  # half-way: cos(π/2) = 0
    assert m.lr_factor(110) == pytest.approx(0.1) and m.lr_factor(500) == pytest.approx(0.1)
    const = AAEModule(model, 10, lr=1e-3)
    assert const.lr_factor(0) == const.lr_factor(10_000) == 1.0
    with pytest.raises(ValueError, match="total_steps"):
        AAEModule(model, 10, schedule="cosine", warmup_steps=10, total_steps=5)
    with pytest.raises(ValueError, match="optim.schedule"):
        AAEModule(model, 10, schedule="step")


def test_batch_norm_variant_round_trips_with_running_statistics(tmp_path):
    torch.manual_seed(0)
    model = AutoEncoder(32, (4, 8, 8, 16), code_dim=6, norm="batch")
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()) == 4 + 3  # not before the sigmoid
    model(torch.rand(8, 3, 32, 32))  # one training-mode pass updates the running statistics
    model.eval()
    loaded = load_autoencoder(save_autoencoder(model, tmp_path / "bn.pt"))
    assert loaded.hparams()["norm"] == "batch"
    x = torch.rand(2, 3, 32, 32)
    assert torch.allclose(loaded.encode(x), model.encode(x), atol=1e-6)
    with pytest.raises(ValueError, match="norm"):
        AutoEncoder(32, (4, 8, 8, 16), norm="layer")


def test_binomial_blur_hand_values_and_constants():
    """[1 2 1]ᵀ[1 2 1] / 16: an impulse spreads into those weights, a constant stays, the size is kept."""
    from rbpf.autoencoder import BinomialBlur

    x = torch.zeros(1, 2, 5, 5)
    x[0, 0, 2, 2] = 16.0
    y = BinomialBlur(2)(x)
    assert y.shape == x.shape and list(BinomialBlur(2).parameters()) == []
    assert torch.allclose(y[0, 0, 1:4, 1:4], torch.tensor([[1.0, 2, 1], [2, 4, 2], [1, 2, 1]]))
    assert y[0, 1].abs().max() == 0 and float(y.sum()) == pytest.approx(16.0)
    assert torch.allclose(BinomialBlur(3)(torch.full((2, 3, 6, 6), 0.7)), torch.full((2, 3, 6, 6), 0.7))


def test_antialiased_encoder_round_trips_and_old_files_load_without_it(tmp_path):
    from rbpf.autoencoder import BinomialBlur

    torch.manual_seed(0)
    model = AutoEncoder(32, (4, 8, 8, 16), code_dim=6, norm="batch", antialias=True).eval()
    assert sum(isinstance(m, BinomialBlur) for m in model.encoder_conv) == 4
    loaded = load_autoencoder(save_autoencoder(model, tmp_path / "aa.pt"))
    x = torch.rand(2, 3, 32, 32)
    assert loaded.antialias and torch.allclose(loaded.encode(x), model.encode(x), atol=1e-6)
    plain = AutoEncoder(32, (4, 8, 8, 16), code_dim=6).eval()
    assert "antialias" not in plain.hparams()  # files written before the option read back unchanged
    assert not load_autoencoder(save_autoencoder(plain, tmp_path / "plain.pt")).antialias
