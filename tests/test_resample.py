import pytest
import torch

from rbpf.filter.resample import effective_sample_size, stratified_resample, systematic_resample


def _counts(idx, n):
    return torch.bincount(idx, minlength=n).double()


def test_systematic_counts_are_floor_or_ceil_and_unbiased():
    g = torch.Generator().manual_seed(0)
    n = 50
    w = torch.rand(n, generator=g) ** 3
    w = w / w.sum()
    expected = n * w.double()
    total = torch.zeros(n, dtype=torch.float64)
    trials = 2000
    for _ in range(trials):
        idx = systematic_resample(w, g)
        c = _counts(idx, n)
        assert torch.all((c == torch.floor(expected)) | (c == torch.ceil(expected)))
        assert torch.all(idx[1:] >= idx[:-1])
        total += c
    # mean offspring ≈ N w_i (each count is a Bernoulli between floor and ceil: std ≤ 0.5/sqrt(trials))
    assert torch.allclose(total / trials, expected, atol=4 * 0.5 / trials**0.5)


def test_stratified_is_unbiased():
    g = torch.Generator().manual_seed(1)
    n = 20
    w = torch.linspace(0.1, 2.0, n)
    total = torch.zeros(n, dtype=torch.float64)
    for _ in range(3000):
        total += _counts(stratified_resample(w, g), n)
    assert torch.allclose(total / 3000, n * w.double() / w.sum(), atol=0.08)


def test_degenerate_weights_and_ess():
    w = torch.zeros(10)
    w[3] = 1.0
    assert torch.all(systematic_resample(w, torch.Generator().manual_seed(0)) == 3)
    assert float(effective_sample_size(w)) == pytest.approx(1.0)
    assert float(effective_sample_size(torch.ones(8))) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="not all zero"):
        systematic_resample(torch.zeros(4))
    with pytest.raises(ValueError, match="1-D"):
        systematic_resample(torch.ones(2, 2))
