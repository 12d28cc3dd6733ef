"""Onboard a new object in one command: check the mesh, write its object config, show what training sees,
train the encoder and its codebook, report the lookup, track a synthetic check sequence with rgb and rgbd, and
write one report that ends with the command to track a real video of it.

    python -m trainers.onboard mesh=path/to/model.{obj,ply,glb} [name=…] [scale=1.0] [recentre=auto|true|false]
        [missing_texture=error|uniform] [symmetry=none] [preset=cpu] [frames=60] [KEY=VALUE training overrides …]

``recentre=auto`` (default) moves the mesh origin to its bounding-box centre when it lies more than a tenth of
the diameter away (poses are still reported in the mesh's own frame). Writes ``conf/object/<name>.yaml``
(``--object-dir`` elsewhere; an existing different file is kept unless ``overwrite=true``) and
``<paths.outputs>/onboard/<name>/`` (``--out`` elsewhere): ``report.md``, ``contact_sheet.png`` (codebook views; training inputs | targets),
``error_over_frames.png``, ``onboard.json``. ``mesh=default`` onboards the built-in object.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import yaml

__all__ = ["main", "onboard", "object_spec"]

log = logging.getLogger(__name__)

_KEYS = {"mesh", "name", "scale", "recentre", "missing_texture", "symmetry", "preset", "frames", "overwrite"}
OBJECT_DIR = Path(__file__).resolve().parents[1] / "conf" / "object"  # the config group Hydra reads objects from


def _number(args: dict, key: str, default, kind: type, above):
    """``args[key]`` (or ``default``) as ``kind``, greater than ``above``; a one-line error naming the argument."""
    raw = args.get(key, default)
    try:
        value = kind(raw)
        if kind is int and str(raw).strip() != str(value):
            raise ValueError
    except (TypeError, ValueError):
        value = None
    if value is None or not value > above:
        what = "an integer" if kind is int else "a number"
        raise ValueError(f"{key}= must be {what} > {above}, got {raw!r}")
    return value


def object_spec(args: dict) -> tuple[dict, list[str]]:
    """The object config of the ``mesh=…`` arguments and the notes of its checks (origin, size, texture).

    Raises:
        FileNotFoundError / ValueError: the mesh cannot be used (one line, naming the file and the fix).
    """
    from rbpf.objects import FarOriginError, load_object

    mesh = args.get("mesh")
    if mesh is None:
        raise ValueError("give the mesh, e.g. mesh=path/to/model.obj (or mesh=default)")
    builtin = mesh == "default"
    name = args.get("name") or ("default" if builtin else Path(mesh).parent.name if Path(mesh).stem.startswith("textured")
                                else Path(mesh).stem)
    spec = {"name": str(name), "path": None if builtin else str(Path(mesh).resolve()),
            "scale": _number(args, "scale", 1.0, float, 0.0), "missing_texture": str(args.get("missing_texture", "error")),
            "uniform_color": [0.7, 0.7, 0.7], "symmetry": None, "textured": None, "recentre": False}
    if args.get("symmetry") not in (None, "none", "null"):
        raise ValueError("symmetry= takes 'none' here; write a symmetry mapping into the object config "
                         "(see conf/object/foam_brick.yaml) and train with trainers.train")
    notes = []
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    objects_log = logging.getLogger("rbpf.objects")
    objects_log.addHandler(handler)
    objects_log.propagate = False  # they become the report's notes (a suggestion it acts on is left out)
    recentre = str(args.get("recentre", "auto")).lower()
    try:
        try:
            model = load_object(spec)
            offset = 0.0 if builtin else float(np.linalg.norm(0.5 * (model.bbox[0] + model.bbox[1])))
        except FarOriginError:  # refused as it is; measured re-centred, unless re-centring is off
            if recentre == "false":
                raise
            model = load_object({**spec, "recentre": True})
            offset = float(np.linalg.norm(model.origin_offset))
    finally:
        objects_log.removeHandler(handler)
        objects_log.propagate = True
    notes += [r.getMessage() for r in records]
    if recentre == "true" or (recentre == "auto" and not builtin and offset > 0.1 * model.diameter):
        spec["recentre"] = True
        notes = [n for n in notes if "object.recentre=true" not in n]  # done, not to be suggested
        notes.append(f"re-centred: the origin lay {100 * offset:.1f} cm from the bounding-box centre "
                     f"({100 * offset / model.diameter:.0f} % of the diameter); poses stay in the mesh's frame")
    elif recentre not in ("auto", "false"):
        raise ValueError(f"recentre must be auto, true or false, got {recentre!r}")
    for note in notes:
        log.warning("mesh check: %s", note)
    return spec, notes


def _tiles(images: list[np.ndarray], columns: int) -> np.ndarray:
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    sheet = np.zeros((rows * h, columns * w, 3), np.uint8)
    for i, image in enumerate(images):
        r, c = divmod(i, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = image
    return sheet


def contact_sheet(cfg, obj, path: Path, n_views: int = 16) -> Path:
    """Codebook views (the canonical view, spread over the rotation grid) above a training batch's inputs and
    targets (domain randomised), as one PNG."""
    import imageio.v3 as iio
    import torch

    from rbpf.codebook import canonical_poses
    from rbpf.render import Renderer
    from rbpf.rotations import EulerGrid
    from trainers.train import build_datamodule, build_view

    view = build_view(cfg, obj)
    grid = EulerGrid(float(cfg.codebook.grid_step_deg))
    idx = np.linspace(0, grid.size - 1, n_views).astype(int)
    with Renderer(view.size, view.size) as renderer:
        views = renderer.render_many(obj, canonical_poses(grid.matrices(torch.float64)[idx].numpy(), view),
                                     view.intrinsics).color
    batch = next(iter(build_datamodule(cfg, obj, view).train_stream().batches()))
    as_u8 = lambda t: (t.clamp(0, 1).permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    k = min(8, batch.input.shape[0])
    rows = [_tiles(list(views), 8), _tiles(list(as_u8(batch.input[:k])), 8), _tiles(list(as_u8(batch.target[:k])), 8)]
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows])
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, sheet)
    return path


def _error_plot(runs: dict, diameter: float, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for variant, run_dir in runs.items():
        d = np.load(run_dir / "distances.npz")
        ax.plot(d["im_id"], 100 * d["add"], label=variant)
    ax.axhline(10 * diameter, color="grey", lw=0.8, ls="--", label="10 % of the diameter")
    ax.set_xlabel("frame")
    ax.set_ylabel("ADD (cm)")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def onboard(args: dict, overrides: list[str], out_root: Path | None, object_dir: Path) -> dict:
    """Every step of the module docstring; returns the summary written to ``onboard.json``.

    Args:
        args: the onboarding settings (``mesh``, ``name``, ``scale``, … : :data:`_KEYS`).
        overrides: Hydra overrides of the training; those of ``paths.*`` (where things are written) apply to
            the check sequences' tracking too.
        out_root: the report's folder (``<out_root>/<name>/``); None → ``<paths.outputs>/onboard``.
        object_dir: where the object config is written (the config group Hydra reads by default).
    """
    from rbpf.io import write_json, write_text
    from rbpf.objects import load_object
    from trainers.demo import compose_config
    from trainers.track import track
    from trainers.train import train

    t_start = time.perf_counter()
    frames = _number(args, "frames", 60, int, 1)  # checked before the minutes of training
    spec, notes = object_spec(args)
    name, preset = spec["name"], str(args.get("preset", "cpu"))
    conf_path = object_dir / f"{name}.yaml"
    text = f"# written by python -m trainers.onboard\n{yaml.safe_dump(spec, sort_keys=False)}"
    if conf_path.is_file() and conf_path.read_text() != text and str(args.get("overwrite", "false")) != "true":
        raise ValueError(f"{conf_path} exists with other settings; pick another name= or pass overwrite=true")
    object_dir.mkdir(parents=True, exist_ok=True)
    write_text(conf_path, text)
    value = lambda v: "null" if v is None else str(v).lower() if isinstance(v, bool) else v
    obj_overrides = [f"object.{k}={value(v)}" for k, v in spec.items() if k != "uniform_color"]
    common = ["object=default", f"preset={preset}"] + obj_overrides
    # the report's tracking command: by name where Hydra finds the config, else the same overrides as here
    by_name = conf_path.parent.resolve() == OBJECT_DIR
    track_object = [f"object={name}"] if by_name else ["object=default"] + obj_overrides
    cfg = compose_config("train", common + overrides)
    out = (Path(cfg.paths.outputs) / "onboard" if out_root is None else out_root) / name
    out.mkdir(parents=True, exist_ok=True)
    track_paths = tuple(f"paths.{k}=" for k in compose_config("track", []).paths)  # not e.g. paths.bench
    paths = [o for o in overrides if o.lstrip("+~").startswith(track_paths)]
    obj = load_object(spec)
    sheet = contact_sheet(cfg, obj, out / "contact_sheet.png")
    t = time.perf_counter()
    metrics = train(cfg, out / "train")
    train_s = time.perf_counter() - t
    lookup = metrics.get("lookup", {})
    runs, tracked = {}, {}
    for variant in ("rgb", "rgbd"):
        occlusion = f"data.full_occlusion=[[{int(frames * 2 / 3)},{max(1, frames // 8)}]]"  # as the default's 40/60
        tcfg = compose_config("track", common + paths + [f"filter={variant}", "data=synthetic",
                                                         f"data.n_frames={frames}", occlusion,
                                                 f"paths.models={cfg.paths.models}", "track.progress=false",
                                                 "evaluation.coverage=false", "output.plots=false"])
        runs[variant] = out / "track" / variant
        m = track(tcfg, runs[variant])
        tracked[variant] = {k: m.get(k) for k in ("add_auc", "adds_auc", "rot_err_deg", "trans_err_cm", "fps",
                                                  "n_lost")}
    plot = _error_plot(runs, obj.diameter, out / "error_over_frames.png")
    summary = {"object": name, "preset": preset, "object_config": str(conf_path), "notes": notes,
               "diameter_m": obj.diameter, "recentred": bool(spec["recentre"]), "train_s": round(train_s, 1),
               "models": str(cfg.paths.models),
               "track_args": [*track_object, f"preset={preset}", f"paths.models={cfg.paths.models}"],
               "lookup": {k: lookup.get(k, {}).get("share_within") for k in ("clean", "augmented", "heldout")},
               "lookup_threshold_deg": float(lookup.get("clean", {}).get("threshold_deg", cfg.codebook.eval_threshold_deg)),
               "spread_p01": metrics.get("spread", {}).get("cosine_p01"), "tracking": tracked,
               "wall_s": round(time.perf_counter() - t_start, 1), "report": str(out / "report.md")}
    write_json(out / "onboard.json", summary)
    write_text(out / "report.md", report(summary, sheet, plot))
    return summary


def report(s: dict, sheet: Path, plot: Path) -> str:
    """The onboarding report in markdown."""
    pct = lambda v: "–" if v is None else f"{100 * v:.1f} %"
    num = lambda v: "–" if v is None else f"{v:.2f}"
    lines = [f"# Onboarding {s['object']} ({s['preset']} preset)", "",
             f"Object config: `{s['object_config']}` · diameter {100 * s['diameter_m']:.1f} cm · "
             f"models: `{s['models']}` · training {s['train_s']:.0f} s · total {s['wall_s']:.0f} s", ""]
    lines += ["## Mesh checks", ""] + ([f"- {n}" for n in s["notes"]] or ["- no warnings"])
    lines += ["", "## What training sees", "", f"![contact sheet]({sheet.name})", "",
              "Top: codebook views (canonical distance, black background). Then a training batch: inputs "
              "(backgrounds, occluders, light, colour, noise) and their targets.", "",
              f"## Codebook lookup (within {s['lookup_threshold_deg']:g}°)", "",
              f"clean {pct(s['lookup']['clean'])} · training-like {pct(s['lookup']['augmented'])} · "
              f"held-out backgrounds {pct(s['lookup']['heldout'])} · 1st-percentile code cosine "
              f"{num(s['spread_p01'])} (near 1: collapsed)", "",
              "## Synthetic check sequence (held-out background)", "",
              "| variant | ADD AUC | ADD-S AUC | rotation err ° | translation err cm | fps | lost frames |",
              "|---|---|---|---|---|---|---|"]
    for variant, m in s["tracking"].items():
        lines.append(f"| {variant} | {num(m['add_auc'])} | {num(m['adds_auc'])} | {num(m['rot_err_deg'])} | "
                     f"{num(m['trans_err_cm'])} | {num(m['fps'])} | {m['n_lost']} |")
    lines += ["", f"![error over frames]({plot.name})", "", "## Track a real video of it", "", "```bash",
              "python -m trainers.track " + " ".join(shlex.quote(a) for a in s["track_args"])
              + " data=video data.path=<clip.mp4> data.intrinsics=<camera.yaml> boxes=first "
              "'boxes.first=[x0,y0,x1,y1]' output.save_overlay=true",
              "```", "", "or from Python: `Tracker.load(\"" + s["models"] + "\", obj=\"" + s["object_config"]
              + "\")` (see the README)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trainers.onboard", description=__doc__.splitlines()[0])
    parser.add_argument("settings", nargs="*", help="mesh=… name=… scale=… recentre=… preset=… and KEY=VALUE "
                        "training overrides")
    parser.add_argument("--out", default=None, help="the report's folder (default: <paths.outputs>/onboard)")
    parser.add_argument("--object-dir", default=str(OBJECT_DIR), help="where <name>.yaml is written (default: "
                        "conf/object, where Hydra finds it as object=<name>)")
    ns = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args, overrides = {}, []
    for item in ns.settings:
        key, sep, value = item.partition("=")
        if not sep:
            parser.exit(2, f"onboard: expected KEY=VALUE, got {item!r}\n")
        (args.__setitem__(key, value) if key in _KEYS else overrides.append(item))
    try:
        summary = onboard(args, overrides, None if ns.out is None else Path(ns.out), Path(ns.object_dir))
    except Exception as err:  # one line, as every entry point
        from trainers.jobs import one_line

        print(f"onboard: {one_line(err)}", file=sys.stderr)
        return 1
    print(f"wrote {summary['report']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
