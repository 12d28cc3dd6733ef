"""bfloat16 only where the device computes it natively (rbpf.precision): the settings that ask for it fall back
to float32 on a CPU that emulates it (measured 6-27x slower there), and say so through the dtype they report."""

import pytest
import torch

import rbpf.precision as precision
from rbpf.precision import compute_dtype, native_bf16, training_precision


@pytest.fixture(params=[True, False], ids=["native", "emulated"])
def cpu_bf16(request, monkeypatch):
    monkeypatch.setattr(precision, "native_bf16", lambda device="cpu": request.param)
    return request.param


def test_compute_dtype_is_bfloat16_only_where_asked_and_native(cpu_bf16):
    assert compute_dtype(False, "cpu") == torch.float32
    assert compute_dtype(True, "cpu") == (torch.bfloat16 if cpu_bf16 else torch.float32)


def test_training_precision_drops_bf16_on_an_emulating_cpu_only(cpu_bf16):
    assert training_precision("bf16-mixed", "cpu") == ("bf16-mixed" if cpu_bf16 else "32-true")
    assert training_precision("bf16-true", "cpu") == ("bf16-true" if cpu_bf16 else "32-true")
    assert training_precision("32-true", "cpu") == "32-true"
    assert training_precision("16-mixed", "gpu") == "16-mixed"  # a GPU's setting is left alone
    assert training_precision("bf16-mixed", "gpu") == "bf16-mixed"


def test_this_machine_is_read_consistently():
    """The probe agrees with what oneDNN's bf16 convolution needs on this CPU (no mocking)."""
    native = native_bf16("cpu")
    assert native == native_bf16(torch.device("cpu"))  # cached, same answer for a device object
    if not torch.backends.mkldnn.is_available():
        pytest.skip("torch built without oneDNN")
    w = torch.rand(4, 3, 3, 3).bfloat16().contiguous(memory_format=torch.channels_last)
    if native:
        torch._C._nn.mkldnn_reorder_conv2d_weight(w.to_mkldnn(), [0, 0], [1, 1], [1, 1], 1, [1, 3, 8, 8])
    else:
        with pytest.raises(RuntimeError):
            torch._C._nn.mkldnn_reorder_conv2d_weight(w.to_mkldnn(), [0, 0], [1, 1], [1, 1], 1, [1, 3, 8, 8])


def test_training_threads_auto_gives_the_render_worker_a_core_only_when_bf16_steps_are_fast():
    from trainers.train import training_threads

    assert training_threads(None) is None and training_threads(3) == 3 and training_threads("2") == 2
    assert training_threads("auto", "bf16-mixed", "cpu") == 1
    assert training_threads("auto", "32-true", "cpu") is None  # torch's own: every core
    assert training_threads("auto", "bf16-mixed", "gpu") is None
    for bad in (0, -1, "many"):
        with pytest.raises(ValueError, match="threads must be a positive integer, null or 'auto'"):
            training_threads(bad)


def test_resolve_threads_resolves_the_precision_for_this_machine_first():
    from omegaconf import OmegaConf

    from rbpf.precision import native_bf16
    from trainers.train import resolve_threads

    def cfg(threads, precision, accelerator="cpu"):
        return OmegaConf.create({"threads": threads, "trainer": {"precision": precision, "accelerator": accelerator}})

    # bf16 asked on a CPU: one thread only where the CPU really runs bf16, else fp32 and torch's threads
    assert resolve_threads(cfg("auto", "bf16-mixed")) == (1 if native_bf16("cpu") else None)
    assert resolve_threads(cfg("auto", "32-true")) is None
    assert resolve_threads(cfg("auto", None)) is None
    assert resolve_threads(cfg(4, "bf16-mixed", "gpu")) == 4
