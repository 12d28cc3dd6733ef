"""The GPU check, prepared for one call on a lent machine: ``python -m trainers.gpu_check`` (``make gpu-check``).

On one CUDA GPU (≤ 8 minutes) it exercises every CUDA path of the framework and writes
``<out>/gpu_check.json`` and ``gpu_check.md``:

1. the renderer on EGL (the platform it picked, one render);
2. filter frame rate at full settings (5° grid = 191,808 bins, the `paper` preset's 128² network, random weights) for
   50 / 100 / 200 / 400 particles, RGB and RGB-D, ``filter.device=cuda``, next to the paper's figures;
3. a real codebook build over the 5° grid (191,808 renders through EGL, encoded on the GPU), wall time;
4. paper-preset training with online rendering, ``trainer=gpu`` then ``trainer=ddp`` (one device): step time,
   samples/s, peak GPU memory.

Without CUDA it runs a reduced version of the same steps on the CPU (the ``smoke`` preset's network instead of the
paper's, 50 particles, a 45° codebook grid, a few ``smoke`` training steps) so the script itself stays tested
(``tests/test_gpu_check.py``); its figures say ``reduced``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

__all__ = ["main", "run_checks", "PAPER_FPS"]

#: The paper's frame rates (2019 GPU) by particle count, for the table.
PAPER_FPS = {"rgb": {50: 20.3, 100: 11.5, 200: 6.1, 400: 3.1}, "rgbd": {50: 14.8, 100: 9.5, 200: 5.0, 400: 2.8}}


def _timed(fn):
    t = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t


def check_renderer() -> dict:
    """Create a renderer (EGL with a GPU), render the default object once."""
    import numpy as np

    from rbpf.objects import default_object
    from rbpf.render import Renderer, select_platform
    from rbpf.camera import Intrinsics

    platform = select_platform()
    with Renderer(128, 128) as renderer:
        T = np.eye(4)
        T[2, 3] = 0.5
        out, seconds = _timed(lambda: renderer.render([(default_object(), T)], Intrinsics(288, 288, 63.5, 63.5, 128, 128)))
    return {"platform": platform, "first_render_s": round(seconds, 4), "drawn_pixels": int((out.depth > 0).sum())}


def preset_network(preset: str) -> dict:
    """The network of a training preset: :class:`rbpf.autoencoder.AutoEncoder`'s arguments from the train
    config's ``model`` (``conf/model/aae.yaml`` with ``conf/preset/train/<preset>.yaml``), without the
    trainer's memory-format switch."""
    from omegaconf import OmegaConf

    from trainers.demo import compose_config

    model = OmegaConf.to_container(compose_config("train", [f"preset={preset}"]).model, resolve=True)
    model.pop("channels_last", None)
    return model


def _encoder(network: dict, device: str = "cpu"):
    """A randomly initialised :class:`rbpf.autoencoder.AutoEncoder` of ``network`` in eval mode, and the
    default object's canonical view at its input size."""
    from rbpf.autoencoder import AutoEncoder
    from rbpf.codebook import CanonicalView
    from rbpf.objects import default_object

    encoder = AutoEncoder(**network).eval().to(device)
    return encoder, CanonicalView.for_object(default_object(), encoder.input_size)


def check_filter(device: str, particles: list[int], frames: int, network: dict, paper_network: bool) -> list[dict]:
    """:func:`rbpf.benchmark.run_one` on the 5° grid (191,808 bins) on ``device``, RGB and RGB-D, with a
    randomly initialised encoder of ``network`` (:func:`preset_network`); ``× paper`` only for the paper's
    network (``paper_network``)."""
    from rbpf.benchmark import _frames, run_one
    from rbpf.codebook import Codebook
    from rbpf.filter import MeshDepthRenderer
    from rbpf.objects import default_object
    from rbpf.render import Renderer
    from rbpf.rotations import EulerGrid

    torch.manual_seed(0)
    encoder, view = _encoder(network)
    grid = EulerGrid(5.0)
    codebook = Codebook(torch.nn.functional.normalize(torch.randn(grid.size, int(network["code_dim"])), dim=1),
                        grid, view, "random-gpu-check", {"diameter": default_object().diameter})
    rows = []
    with Renderer(64, 64) as renderer:
        for variant in ("rgb", "rgbd"):
            depth = MeshDepthRenderer(renderer, default_object()) if variant == "rgbd" else None
            clip = _frames(frames + 2, variant == "rgbd")
            for n in particles:
                r = run_one(encoder, codebook, n, variant, True, clip, device, depth)
                r["paper_fps"] = PAPER_FPS[variant].get(n)
                r["vs_paper"] = round(r["fps"] / r["paper_fps"], 2) if r["paper_fps"] and paper_network else None
                rows.append(r)
                print(f"filter {variant} N={n}: {r['fps']} fps (paper {r['paper_fps']})", flush=True)
    return rows


def check_codebook(device: str, step_deg: float, network: dict) -> dict:
    """Build a real codebook of the default object (an untrained encoder of ``network``) over the ``step_deg``
    grid."""
    from rbpf.codebook import build_codebook
    from rbpf.objects import default_object
    from rbpf.render import Renderer
    from rbpf.rotations import EulerGrid

    obj = default_object()
    encoder, view = _encoder(network, device)
    grid = EulerGrid(step_deg)
    with Renderer(view.size, view.size) as renderer:
        book, seconds = _timed(lambda: build_codebook(encoder, renderer, obj, grid, view, batch_size=512,
                                                      device=device, progress=False))
    print(f"codebook {grid.size} views: {seconds:.1f} s", flush=True)
    return {"views": grid.size, "grid_step_deg": step_deg, "build_s": round(seconds, 2),
            "views_per_s": round(grid.size / seconds, 1), "render_s": book.meta.get("render_s"),
            "encode_s": book.meta.get("encode_s")}


def check_training(out: Path, preset: str, trainer: str, steps: int) -> dict:
    """A short ``trainers.train`` run (online rendering, no codebook): step time, samples/s, peak memory."""
    from trainers.demo import compose_config
    from trainers.train import train

    overrides = [f"preset={preset}", f"trainer={trainer}", f"trainer.max_steps={steps}", "codebook.build=false",
                 "reuse=false", "resume=false", f"paths.outputs={out / 'train' / trainer}",
                 f"trainer.val_check_interval={steps}", f"trainer.ckpt_every_n_steps={steps}"]
    cfg = compose_config("train", overrides)
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    metrics = train(cfg, out / "train" / trainer / "run")
    peak = torch.cuda.max_memory_allocated() / 2**30 if torch.cuda.is_available() else None
    row = {"trainer": trainer, "preset": preset, "steps": metrics["global_step"],
           "step_s": round(1.0 / metrics["steps_per_s"], 4) if metrics.get("steps_per_s") else None,
           "samples_per_s": round(metrics["samples_per_s"], 1) if metrics.get("samples_per_s") else None,
           "batch": int(cfg.data.batch_size), "peak_gpu_gib": None if peak is None else round(peak, 2)}
    print(f"training {trainer} {preset}: {row}", flush=True)
    return row


def run_checks(out: Path, reduced: bool) -> dict:
    """Every check in turn; a failing check is recorded with its one-line error and the others still run."""
    from trainers.jobs import one_line

    device = "cuda" if torch.cuda.is_available() and not reduced else "cpu"
    preset = "smoke" if reduced else "paper"  # whose network the filter and codebook checks run
    plan = {
        "renderer": check_renderer,
        "filter": lambda: check_filter(device, [50] if reduced else [50, 100, 200, 400], 2 if reduced else 8,
                                       preset_network(preset), not reduced),
        "codebook": lambda: check_codebook(device, 45.0 if reduced else 5.0, preset_network(preset)),
        "training": lambda: [check_training(out, preset, t, 4 if reduced else 30)
                             for t in (("cpu",) if reduced else ("gpu", "ddp"))],
    }
    report = {"mode": "reduced (CPU)" if reduced else "full (CUDA)", "device": device, "network": preset,
              "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None, "torch": torch.__version__}
    t0 = time.perf_counter()
    for name, fn in plan.items():
        try:
            report[name], seconds = _timed(fn)
            report[f"{name}_wall_s"] = round(seconds, 1)
        except Exception as err:  # one failed check must not hide the others' figures
            report[name] = {"error": one_line(err)}
            print(f"{name}: FAILED {one_line(err)}", flush=True)
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    if torch.cuda.is_available():
        report["peak_gpu_gib"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
    return report


def markdown(report: dict) -> str:
    lines = [f"# GPU check — {report['mode']}, device {report['device']}, GPU {report['gpu']}, torch {report['torch']}, "
             f"the {report['network']} preset's network",
             "", f"wall time {report['wall_s']} s"]
    if isinstance(report.get("filter"), list):
        lines += ["", "| variant | particles | fps | paper fps | × paper | frame ms |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['variant']} | {r['particles']} | {r['fps']} | {r['paper_fps']} | {r['vs_paper']} | "
                  f"{r['frame_ms']} |" for r in report["filter"]]
    for key in ("renderer", "codebook", "training"):
        lines += ["", f"{key}: `{json.dumps(report.get(key))}`"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m trainers.gpu_check", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="outputs/bench/gpu_check", help="folder for gpu_check.json / .md")
    parser.add_argument("--reduced", action="store_true", help="the reduced CPU version even where CUDA exists")
    args = parser.parse_args(argv)
    reduced = args.reduced or not torch.cuda.is_available()
    out = Path(args.out)
    report = run_checks(out, reduced)
    from rbpf.io import write_json, write_text

    write_json(out / "gpu_check.json", report)
    write_text(out / "gpu_check.md", markdown(report))
    print(markdown(report) + f"\nwrote {out / 'gpu_check.json'}")
    return report


if __name__ == "__main__":
    main()
