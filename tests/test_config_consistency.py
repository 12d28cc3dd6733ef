"""Every config of conf/ composes, and what it sets maps onto the library's dataclasses. One source of truth:
the dataclass. ``conf/filter`` and ``conf/data/synthetic*`` build on schemas made from FilterConfig and
SequenceConfig and ``data.augment`` on AugmentConfig's (trainers.schemas), so they hold only what differs, a key
without a field fails at composition and so does a value of the wrong type."""

import subprocess
import sys
from dataclasses import MISSING, fields
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from conftest import compose
from datamodules.augment_config import AugmentConfig
from datamodules.synthetic import SequenceConfig
from rbpf.filter import FilterConfig

CONF = Path(__file__).resolve().parents[1] / "conf"
INTERPOLATED = {"seed", "device"}  # set from the top-level config (${seed}, ${device})


def _names(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _default(f):
    return f.default if f.default is not MISSING else f.default_factory()


def _norm(v):
    if isinstance(v, (list, tuple)):
        return tuple(_norm(x) for x in v)
    return v


def _check_defaults(node: dict, cls, where: str, skip=frozenset()) -> None:
    known = {f.name: _default(f) for f in fields(cls) if f.init}
    extra = sorted(set(node) - set(known) - {"_target_"} - set(skip))
    assert not extra, f"{where}: keys without a {cls.__name__} field: {extra}"
    wrong = {k: (node[k], known[k]) for k in node if k in known and k not in skip and _norm(node[k]) != _norm(known[k])}
    assert not wrong, f"{where}: YAML default ≠ {cls.__name__} default (yaml, dataclass): {wrong}"


def _node(path: Path, keys: tuple) -> dict:
    node = OmegaConf.to_container(OmegaConf.load(path))
    for k in keys:
        node = node.get(k) or {}
    return node


SCHEMA_BACKED = [  # (dataclass, its schema, the YAML files and the node in them that it backs)
    (FilterConfig, "filter", [CONF / "filter" / f"{n}.yaml" for n in _names("filter")], ()),
    (SequenceConfig, "synthetic", [CONF / "data" / f"{n}.yaml" for n in _names("data") if n.startswith("synthetic")], ()),
    (AugmentConfig, "augment", [CONF / "data" / "render_ae.yaml"], ("augment",)),
    (AugmentConfig, "augment", sorted((CONF / "preset" / "train").glob("*.yaml")), ("data", "augment")),
]


@pytest.mark.parametrize("cls, schema_name, files, keys", SCHEMA_BACKED,
                         ids=["filter", "synthetic", "render_ae", "train presets"])
def test_schema_backed_files_hold_only_what_differs_and_the_schema_holds_every_default(cls, schema_name, files, keys):
    from trainers.schemas import SCHEMAS

    schema = OmegaConf.to_container(OmegaConf.structured(SCHEMAS[("schema", schema_name)]))
    known = {f.name: _default(f) for f in fields(cls) if f.init}
    assert {k: _norm(v) for k, v in schema.items() if k in known} == {k: _norm(v) for k, v in known.items()}
    for path in files:
        name, group = path.stem, path.parent.relative_to(CONF)
        raw = _node(path, keys)
        raw.pop("defaults", None)
        named = INTERPOLATED | {"variant"}  # each filter file names its variant, rgb.yaml too
        repeated = {k: v for k, v in raw.items() if k in known and k not in named and _norm(v) == _norm(known[k])}
        assert not repeated, f"conf/{group}/{name}.yaml repeats dataclass defaults: {repeated}"
        assert set(raw) - set(known) <= {"source", "_target_"}, f"conf/{group}/{name}.yaml: keys without a field"


@pytest.mark.parametrize("override, message", [("filter.init_depth_spread=0.25", "init_depth_spread"),
                                               ("filter.num_particles=many", "num_particles"),
                                               ("data.n_frames=1.5", "n_frames")])
def test_a_key_without_a_field_or_a_wrong_type_fails_at_composition(override, message):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match=message):
        compose("track", [override])
    with pytest.raises(ConfigCompositionException, match="shift_pixels"):
        compose("train", ["data.augment.shift_pixels=4"])


def test_the_yaml_check_catches_a_stray_key_and_a_wrong_default():
    with pytest.raises(AssertionError, match="without a FilterConfig field"):
        _check_defaults({"alpha": 0.5, "init_depth_spread": 0.25}, FilterConfig, "x")
    with pytest.raises(AssertionError, match="alpha"):
        _check_defaults({"alpha": 0.7}, FilterConfig, "x")


PRESETS = ("smoke", "cpu", "paper")


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("filt", _names("filter"))
def test_every_filter_and_preset_builds_a_filter_config(preset, filt):
    from trainers.track import filter_settings

    values, source = filter_settings(compose("track", [f"preset={preset}", f"filter={filt}"]))
    assert set(values) <= {f.name for f in fields(FilterConfig)}
    if values["variant"] != "single_frame":  # the baseline reads a few of the keys, the filter all of them
        assert FilterConfig.from_dict(values).variant == filt
    assert (source is not None) == (filt == "plusplus")


@pytest.mark.parametrize("data", [d for d in _names("data") if d.startswith("synthetic")])
def test_every_synthetic_data_config_builds_a_sequence_config(data):
    from trainers.track import sequence_config

    assert sequence_config(compose("track", [f"data={data}"])).n_frames >= 1


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("obj", _names("object"))
def test_every_training_config_builds_its_augmentation_and_backgrounds(preset, obj):
    import inspect

    from datamodules.backgrounds import BackgroundSource

    cfg = compose("train", [f"preset={preset}", f"object={obj}"])
    AugmentConfig(**OmegaConf.to_container(cfg.data.augment, resolve=True))
    bg = OmegaConf.to_container(cfg.data.backgrounds, resolve=True)
    accepted = set(inspect.signature(BackgroundSource.__init__).parameters) | \
        set(inspect.signature(BackgroundSource.from_config).parameters) - {"kwargs"}
    assert set(bg) <= accepted, f"data.backgrounds keys without a BackgroundSource argument: {set(bg) - accepted}"


@pytest.mark.parametrize("experiment", _names("experiment"))
def test_every_experiment_composes(experiment):
    cfg = compose("track", [f"experiment={experiment}"], hydra_config=True)
    assert cfg.hydra.sweeper.params, f"experiment {experiment} sweeps nothing"


def test_the_synthetic_sequence_follows_the_run_seed():
    from trainers.track import sequence_config

    a, b = (sequence_config(compose("track", [f"seed={s}"])) for s in (0, 1))
    assert (a.seed, b.seed) == (0, 1)  # `-m seed=0,1,2` tracks three sequences, not one three times


def test_the_benchmark_times_the_cpu_preset_s_own_network_and_grid():
    from rbpf.benchmark import CPU_PRESET_GRID_DEG, CPU_PRESET_NETWORK

    cfg = compose("train", ["preset=cpu"])
    assert CPU_PRESET_NETWORK == {"input_size": cfg.model.input_size, "channels": tuple(cfg.model.channels),
                                  "code_dim": cfg.model.code_dim}
    assert CPU_PRESET_GRID_DEG == cfg.codebook.grid_step_deg


def test_the_schemas_leave_lightning_out_of_the_entry_points_that_do_not_train():
    """Registering the schemas (every ``import trainers``) loads no Lightning: ``trainers.evaluate``,
    ``trainers.compare`` and ``trainers.codebook`` never load it, ``trainers.track`` only for its logger once the
    settings are checked and the models loaded, so their ``--help`` and one-line errors come 5 s sooner on a
    2-core AVX2 host (``track --help`` 13.9 → 8.5 s, 2026-12-25); nor does the training pairs' stream. Nor does
    ``trainers.train``, which loads Lightning only to fit: a spawned DataLoader worker imports its parent's main
    module, so the training and validation workers of ``python -m trainers.train`` start without it (the import
    9.3 → 5.0 s there, each worker's start; the stream test's worker 24.5 → 11.3 s); the demo, onboarding and
    generalisation entry points import it inside their functions and stay free of it too."""
    probe = ("import sys, trainers.track, trainers.evaluate, trainers.compare, trainers.codebook, datamodules.ae_stream, "
             "trainers.train, trainers.demo, trainers.onboard, trainers.generalisation; "
             "print(sorted(m for m in ('lightning', 'lightning.pytorch', 'torchmetrics', 'scipy.signal') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=CONF.parent, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
