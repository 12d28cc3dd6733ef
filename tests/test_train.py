import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from rbpf.autoencoder import load_encoder
from rbpf.codebook import Codebook
from rbpf.precision import native_bf16

ROOT = Path(__file__).resolve().parents[1]


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("train", overrides=["preset=smoke", f"paths.outputs={tmp_path}", *overrides])


def test_config_composes_presets_and_topk():
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        paper = compose("train", overrides=["preset=paper"])
        fuze = compose("train", overrides=["preset=cpu", "object=foam_brick"])
    assert paper.model.input_size == 128 and paper.data.batch_size == 64 and paper.trainer.max_steps == 150000
    assert paper.codebook.grid_step_deg == 5 and paper.optim.lr == pytest.approx(2e-4)
    # The paper's recipe: every sample (and occluder) rendered online, constant learning rate.
    assert paper.data.pool_size is None and paper.data.augment.sprite_pool is None
    assert paper.optim.schedule == "constant"
    assert fuze.data.pool_size >= fuze.data.batch_size and fuze.optim.schedule == "cosine"
    assert fuze.paths.models == "outputs/models/061_foam_brick/cpu"


def test_train_key_ignores_logging_but_not_training_numbers():
    from rbpf.objects import default_object
    from trainers.train import train_key

    obj = default_object()
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        base, quiet, lr, steps = (compose("train", overrides=["preset=smoke", *o]) for o in
                                  ([], ["trainer.enable_progress_bar=true", "log.image_every=7"], ["optim.lr=0.01"],
                                   ["trainer.max_steps=41"]))
    assert train_key(base, obj) == train_key(quiet, obj)
    assert train_key(base, obj) != train_key(lr, obj) and train_key(base, obj) != train_key(steps, obj)
    assert train_key(base, obj, with_max_steps=False) == train_key(steps, obj, with_max_steps=False)
    # under a cosine schedule every step's learning rate depends on max_steps: another length, another run
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cos, cos_long = (compose("train", overrides=["preset=smoke", "optim.schedule=cosine", o])
                         for o in ("trainer.max_steps=40", "trainer.max_steps=41"))
    assert train_key(cos, obj, with_max_steps=False) != train_key(cos_long, obj, with_max_steps=False)


def test_train_key_leaves_out_a_new_augmentation_option_at_its_neutral_value():
    """``data.augment.reshift=false`` is the stream from before the option existed: models trained then are still
    reused; ``true`` changes the stream, so the key."""
    from omegaconf import OmegaConf

    from rbpf.objects import default_object
    from trainers.train import train_key

    obj = default_object()
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        off, on = (compose("train", overrides=["preset=smoke", f"data.augment.reshift={v}"]) for v in ("false", "true"))
    before = OmegaConf.create(OmegaConf.to_container(off))  # untyped: a schema-backed node keeps its keys
    del before.data.augment["reshift"]
    assert train_key(off, obj) == train_key(before, obj) != train_key(on, obj)
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        plain, aa = (compose("train", overrides=["preset=smoke", f"model.antialias={v}"]) for v in ("false", "true"))
    del before.model["antialias"]
    assert train_key(plain, obj) == train_key(before, obj) != train_key(aa, obj)
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        wide = compose("train", overrides=["preset=smoke", "loss.code_weight=0.2", "loss.code_wrong_scale=[0.1,0.4]"])
        narrow = compose("train", overrides=["preset=smoke", "loss.code_weight=0.2"])
    before = OmegaConf.create(OmegaConf.to_container(narrow))
    del before.loss["code_wrong_scale"]
    assert train_key(narrow, obj) == train_key(before, obj) != train_key(wide, obj)


@pytest.mark.slow
def test_smoke_run_lowers_heldout_loss_and_exports(tmp_path):
    cmd = [sys.executable, "-m", "trainers.train", "preset=smoke", f"paths.outputs={tmp_path}",
           "codebook.grid_step_deg=30", "codebook.eval_n=16"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = tmp_path / "train" / "default" / "smoke"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["global_step"] == 40 and metrics["reused"] is False
    assert metrics["heldout_loss_final"] < 0.7 * metrics["heldout_loss_initial"]  # measured ≈ 0.57
    # trainer=cpu asks for bf16-mixed: it runs so only where this CPU computes bf16 natively
    assert metrics["precision"] == ("bf16-mixed" if native_bf16("cpu") else "32-true")
    models = tmp_path / "models" / "default" / "smoke"
    encoder = load_encoder(models / "encoder.pt")
    assert encoder.input_size == 64
    book = Codebook.load(models / "codebook.pt", expected_key=json.loads(
        (models / "lookup.json").read_text())["codebook_key"])
    assert book.grid.step_deg == 30 and book.codes.shape[1] == encoder.code_dim
    # a smoke codebook tells rotations apart: measured 1st-percentile pairwise cosine 0.03 (0.99997 before
    # BatchNorm and the code-consistency loss); the spread and the calibrated threshold travel with it
    assert metrics["spread"]["cosine_p01"] < 0.9 and book.meta["spread"]["cosine_p01"] < 0.9
    assert 0.0 < book.meta["lost_threshold"] < 1.0 and book.boxes is not None
    assert set(metrics["lookup"]) >= {"clean", "augmented", "heldout", "spread", "lost_threshold"}
    assert (run / "checkpoints" / "last.ckpt").is_file() and (run / "config.yaml").is_file()
    assert list((run / "logs").glob("version_*/images/train_step*.png"))
    assert list((run / "logs").glob("version_*/metrics.csv"))


@pytest.mark.slow
def test_killed_run_resumes_from_last_checkpoint(tmp_path):
    from trainers.train import train

    common = ["codebook.build=false", "trainer.ckpt_every_n_steps=3", "trainer.val_check_interval=3",
              "data.batch_size=4"]
    run_dir = tmp_path / "run"
    first = train(_cfg(tmp_path, "trainer.max_steps=6", *common), run_dir)
    assert first["start_step"] == 0 and first["global_step"] == 6 and first["resumed_from"] is None
    weights = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    # The run "dies" after step 6; restarting with the same config (more steps) continues from last.ckpt.
    second = train(_cfg(tmp_path, "trainer.max_steps=9", *common), run_dir)
    assert second["resumed_from"].endswith("last.ckpt")
    assert second["start_step"] == 6 and second["global_step"] == 9
    assert second["heldout_loss_initial"] == first["heldout_loss_initial"]
    resumed = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    assert any(not torch.equal(weights[k], resumed[k]) for k in weights)


def _validations(run_dir: Path) -> list[int]:
    """The logged steps of every held-out validation of a run (its CSV logger's ``val/loss`` rows; Lightning logs
    one inside the fit at the global step less one)."""
    import csv

    rows = [r for f in sorted((run_dir / "logs").glob("version_*/metrics.csv")) for r in csv.DictReader(f.open())]
    return [int(r["step"]) for r in rows if r.get("val/loss")]


def _validate_checkpoint(cfg, checkpoint: Path) -> float:
    """The held-out loss of a checkpoint's weights, validated afresh (its own trainer, no logger) at the precision
    the training resolved into ``cfg`` (bf16 where the CPU computes it natively)."""
    import lightning.pytorch as pl

    from trainers.jobs import build_object
    from trainers.train import build_datamodule, build_module, build_view

    obj = build_object(cfg.object)
    module = build_module(cfg, obj)
    module.load_state_dict(torch.load(checkpoint, weights_only=False)["state_dict"])
    trainer = pl.Trainer(accelerator="cpu", devices=1, precision=cfg.trainer.precision, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False)
    out = trainer.validate(module, datamodule=build_datamodule(cfg, obj, build_view(cfg, obj)), verbose=False)
    return float(out[0]["val/loss"])


def test_the_final_held_out_loss_is_the_fit_s_last_validation_when_it_ran_at_the_last_step(tmp_path):
    """Every preset validates at its last step (``val_check_interval`` divides ``max_steps``): the final held-out
    loss is that validation's, not a second one of the same weights on the same batches; where the fit stopped
    between validations it is validated once more. Either way it equals a fresh validation of the exported
    weights."""
    from trainers.train import train

    common = ["codebook.build=false", "trainer.ckpt_every_n_steps=100", "trainer.val_check_interval=3",
              "data.batch_size=4"]
    # 6 steps: the untrained loss, steps 3 and 6 (4 validations before); 4 steps: the untrained loss, step 3, then 4
    for steps in (6, 4):
        cfg = _cfg(tmp_path, f"trainer.max_steps={steps}", *common)
        run_dir = tmp_path / f"run{steps}"
        metrics = train(cfg, run_dir)
        assert metrics["global_step"] == steps and len(_validations(run_dir)) == 3
        fresh = _validate_checkpoint(cfg, run_dir / "checkpoints" / "last.ckpt")
        assert metrics["heldout_loss_final"] == pytest.approx(fresh, rel=1e-6)


def test_a_checkpoint_past_max_steps_is_never_exported_as_a_shorter_run(tmp_path):
    """A longer run of the same configuration left its checkpoint in the run folder. Under a constant learning
    rate it is this configuration's, but Lightning would stop at once and export its later weights under the
    shorter run's key: it is parked, the shorter run trains from step 0, and a run long enough resumes it again.
    Under cosine the two lengths are two configurations (parked the same way); a ``ckpt_path`` past max_steps is
    refused in one line."""
    from trainers.train import train

    common = ["codebook.build=false", "trainer.ckpt_every_n_steps=3", "trainer.val_check_interval=3",
              "data.batch_size=4"]
    for schedule in (["optim.schedule=constant"], ["optim.schedule=cosine", "optim.warmup_steps=0"]):
        run_dir = tmp_path / schedule[0].split("=")[1]
        long = train(_cfg(tmp_path, "trainer.max_steps=6", *schedule, *common), run_dir)
        weights = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
        short = train(_cfg(tmp_path, "trainer.max_steps=3", *schedule, *common), run_dir)
        assert short["resumed_from"] is None and short["start_step"] == 0 and short["global_step"] == 3
        parked = list((run_dir / "checkpoints" / "other").glob("*/last.ckpt"))
        assert len(parked) == 1 and torch.load(parked[0], weights_only=False)["global_step"] == 6
        kept = torch.load(parked[0], weights_only=False)["state_dict"]
        assert all(torch.equal(weights[k], kept[k]) for k in weights)  # the longer run's work, untouched
    # constant: the longer run's checkpoint is this configuration's; a run of 9 steps continues it from step 6
    again = train(_cfg(tmp_path, "trainer.max_steps=9", "optim.schedule=constant", *common), tmp_path / "constant")
    assert again["start_step"] == 6 and again["global_step"] == 9 and long["global_step"] == 6
    with pytest.raises(ValueError, match=r"ckpt_path: .*last\.ckpt is at step 9, past trainer\.max_steps=3") as e:
        train(_cfg(tmp_path, "trainer.max_steps=3", f"ckpt_path={tmp_path / 'constant' / 'checkpoints' / 'last.ckpt'}",
                   *common), tmp_path / "explicit")
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_matching_train_key_reuses_encoder_and_codebook(tmp_path, caplog):
    import logging

    from trainers.train import train

    common = ["codebook.grid_step_deg=45", "codebook.evaluate=false", "trainer.max_steps=4",
              "trainer.val_check_interval=4", "trainer.ckpt_every_n_steps=4", "data.batch_size=4"]
    run_dir = tmp_path / "run"
    first = train(_cfg(tmp_path, *common), run_dir)
    assert first["reused"] is False and first["global_step"] == 4
    encoder = tmp_path / "models" / "default" / "smoke" / "encoder.pt"
    stamp = encoder.stat().st_mtime_ns, (run_dir / "checkpoints" / "last.ckpt").stat().st_mtime_ns
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="trainers.train"):
        again = train(_cfg(tmp_path, *common, "trainer.enable_progress_bar=true"), run_dir)  # logging flags don't count
    assert again["reused"] is True and "reused" in caplog.text
    assert again["global_step"] == 4 and again["train_key"] == first["train_key"]
    assert (encoder.stat().st_mtime_ns, (run_dir / "checkpoints" / "last.ckpt").stat().st_mtime_ns) == stamp
    # Another training number → a new key: trained from scratch (the old checkpoint is not resumed).
    changed = train(_cfg(tmp_path, *common, "optim.lr=1e-3"), run_dir)
    assert changed["reused"] is False and changed["start_step"] == 0 and changed["resumed_from"] is None
    assert changed["train_key"] != first["train_key"] and encoder.stat().st_mtime_ns != stamp[0]
    # … and the first config's models are not lost: they moved to replaced/<its key>/, whole
    kept = encoder.parent / "replaced" / first["train_key"][:12]
    assert sorted(p.name for p in kept.iterdir()) == ["codebook.pt", "encoder.pt", "metrics.json"]
    assert json.loads((kept / "metrics.json").read_text())["train_key"] == first["train_key"]
    # reuse=false forces training even when everything matches.
    forced = train(_cfg(tmp_path, *common, "optim.lr=1e-3", "reuse=false", "resume=false"), run_dir)
    assert forced["reused"] is False and forced["global_step"] == 4


@pytest.mark.slow
def test_a_new_symmetry_reuses_the_models_but_measures_their_lookup_again(tmp_path):
    from trainers.train import train

    common = ["codebook.grid_step_deg=45", "trainer.max_steps=2", "trainer.val_check_interval=2",
              "data.batch_size=4", "codebook.eval_n=8"]
    first = train(_cfg(tmp_path, *common), tmp_path / "run")
    book = tmp_path / "models" / "default" / "smoke" / "codebook.pt"
    assert Codebook.load(book).meta["lookup_symmetry"]["kind"] == "none"
    turned = ["+object.symmetry={kind: discrete, axis: [0, 0, 1], order: 2}"]
    again = train(_cfg(tmp_path, *common, *turned), tmp_path / "run")
    assert again["reused"] is True and again["train_key"] == first["train_key"]
    meta = Codebook.load(book).meta
    assert meta["lookup_symmetry"]["kind"] == "discrete" and len(meta["lookup_symmetry"]["transforms"]) == 2
    assert again["lookup"]["clean"]["n"] == 8
    # the lookup is current now: a third call reuses it as it is
    third = train(_cfg(tmp_path, *common, *turned), tmp_path / "run")
    assert third["reused"] is True and "clean" in third["lookup"]



@pytest.mark.slow
def test_a_codebook_built_on_its_own_is_calibrated_for_the_tracker(tmp_path):
    """``trainers.codebook action=build`` (e.g. ``rebuild=true`` after a grid change) evaluates the codebook it
    builds, so the tracker finds its failure threshold instead of falling back to 0.5 (found 2026-12-25: a
    rebuilt banana codebook tracked with 0.5 instead of its calibrated 0.95, ADD AUC 35.1 → 3.5)."""
    from rbpf.filter.rbpf import FALLBACK_LOST_THRESHOLD, resolve_lost_threshold
    from trainers.codebook import codebook_task
    from trainers.train import train

    common = ["codebook.grid_step_deg=45", "trainer.max_steps=2", "trainer.val_check_interval=2",
              "data.batch_size=4", "codebook.eval_n=8"]
    train(_cfg(tmp_path, *common, "codebook.evaluate=false"), tmp_path / "run")
    path = tmp_path / "models" / "default" / "smoke" / "codebook.pt"
    uncalibrated = Codebook.load(path)
    assert "lost_threshold" not in uncalibrated.meta
    with pytest.warns(UserWarning, match="codebook.evaluate=false"):
        assert resolve_lost_threshold(None, uncalibrated) == FALLBACK_LOST_THRESHOLD

    def codebook(*overrides):
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("codebook", overrides=["preset=smoke", f"paths.outputs={tmp_path}", *common, *overrides])
        return codebook_task(cfg, tmp_path / "codebook_run")

    built = codebook("action=build")  # the same key: loaded, then evaluated since it lacks the threshold
    meta = Codebook.load(path).meta
    assert built["lookup"]["clean"]["n"] == 8 and meta["lookup"]["clean"]["n"] == 8
    assert meta["lost_threshold"] == built["lookup"]["lost_threshold"]["lost_threshold"]
    assert resolve_lost_threshold(None, Codebook.load(path)) == pytest.approx(meta["lost_threshold"])
    rebuilt = codebook("action=build", "rebuild=true", "codebook.grid_step_deg=30")  # another grid: built anew
    book = Codebook.load(path)
    meta = book.meta
    assert book.grid.step_deg == 30
    assert "lookup" in rebuilt and meta["lost_threshold"] == rebuilt["lookup"]["lost_threshold"]["lost_threshold"]
    again = codebook("action=build", "codebook.grid_step_deg=30")  # calibrated and current: nothing to do
    assert "lookup" not in again
    skipped = codebook("action=build", "rebuild=true", "codebook.grid_step_deg=45", "codebook.evaluate=false")
    assert "lookup" not in skipped and "lost_threshold" not in Codebook.load(path).meta


@pytest.mark.slow
def test_a_diverged_training_exports_nothing(tmp_path):
    """NaN weights are refused in one line before they become an encoder and a codebook of NaN codes (found
    2026-12-25: ``loss.code_weight=nan`` exported both and exited 0; the tracker then failed in an eigensolver)."""
    from trainers.train import train

    cfg = _cfg(tmp_path, "optim.lr=1e30", "trainer.max_steps=4", "trainer.val_check_interval=4",
               "codebook.grid_step_deg=45", "codebook.evaluate=false", "data.batch_size=4")
    with pytest.raises(FloatingPointError, match=r"training diverged by step 4: \d+ weight tensors .* nothing exported"):
        train(cfg, tmp_path / "run")
    assert not (tmp_path / "models" / "default" / "smoke" / "encoder.pt").exists()


@pytest.mark.slow
def test_a_bad_codebook_beside_a_matching_encoder_rebuilds_only_the_codebook(tmp_path):
    """An unreadable ``codebook.pt`` (its error says "delete it and rebuild it") no longer makes a matching
    encoder train again from step 0: the encoder is reused and only its codebook built and evaluated anew."""
    from trainers.train import train

    common = ["codebook.grid_step_deg=45", "trainer.max_steps=2", "trainer.val_check_interval=2",
              "data.batch_size=4", "codebook.eval_n=8"]
    first = train(_cfg(tmp_path, *common), tmp_path / "run")
    models = tmp_path / "models" / "default" / "smoke"
    stamp = (models / "encoder.pt").stat().st_mtime_ns
    good = Codebook.load(models / "codebook.pt")
    (models / "codebook.pt").write_bytes((models / "codebook.pt").read_bytes()[:5000])  # truncated
    again = train(_cfg(tmp_path, *common), tmp_path / "run")
    assert again["reused"] is True and again["train_key"] == first["train_key"]
    assert "not a readable" in again["codebook_rebuilt"] and (models / "encoder.pt").stat().st_mtime_ns == stamp
    book = Codebook.load(models / "codebook.pt")
    assert book.key == good.key and torch.equal(book.codes, good.codes)  # the same encoder's codes
    assert book.meta["lost_threshold"] == pytest.approx(good.meta["lost_threshold"])
    assert json.loads((models / "metrics.json").read_text())["codebook_rebuilt"] == again["codebook_rebuilt"]
    third = train(_cfg(tmp_path, *common), tmp_path / "run")  # all well again: plain reuse (the record stays)
    assert third["reused"] is True and third["codebook"] == str(models / "codebook.pt")
    assert (models / "encoder.pt").stat().st_mtime_ns == stamp and Codebook.load(models / "codebook.pt").key == good.key

def test_each_job_of_a_training_sweep_has_its_own_models_folder():
    from trainers.train import job_models_dir

    base = Path("outputs/models/fuze/cpu")
    # overrides that choose the object, the preset or where things go keep the object's usual folder
    assert job_models_dir(base, ["object=fuze", "preset=cpu", "hydra/launcher=joblib", "paths.outputs=/x",
                                 "object.obj_id=3", "logger=tensorboard"]) == base
    # the others name the job's folder, sorted, whatever their order on the command line
    assert job_models_dir(base, ["trainer.max_steps=4800", "object=fuze", "optim.lr=0.001"]) == \
        base / "optim.lr=0.001,trainer.max_steps=4800"
    assert job_models_dir(base, ["+data.augment.reshift=true", "trainer=gpu"]) == \
        base / "data.augment.reshift=true,trainer=gpu"
    assert job_models_dir(base, ["model.channels=[8,16,16,32]", "data.backgrounds.folder=/data/voc/JPEG"]) == \
        base / "data.backgrounds.folder=_data_voc_JPEG,model.channels=[8,16,16,32]"
    # another field of the object changes the weights; quotes, spaces and interpolations never reach the name
    assert job_models_dir(base, ["object=fuze", "object.recentre=false"]) == base / "object.recentre=false"
    assert job_models_dir(base, ["name='a b'", "seed=${x}"]) == base / "name=_a_b_,seed=__x_"
    long = job_models_dir(base, [f"loss.code_zoom=[0.{i},0.9]" for i in range(30)]).name
    assert len(long) == 113 and long.startswith("loss.code_zoom=[0.0,0.9]")
    # what the whole sweep shares tells no two jobs apart: the README's 21-object training keeps each usual folder
    paper = ["object=bop", "object.obj_id=3", "preset=paper", "trainer=gpu", "data.backgrounds.folder=/voc/JPEG"]
    assert job_models_dir(base, paper, swept={"object.obj_id"}) == base
    assert job_models_dir(base, [*paper, "optim.lr=0.001"], swept={"object.obj_id", "optim.lr"}) == base / "optim.lr=0.001"
    # a swept group placed at another package (Hydra names it by its group) names each job's folder
    assert job_models_dir(base, ["+model@m.x=a"], swept={"model"}) == base / "model_m.x=a"
    assert job_models_dir(base, ["+model@m.x=a"], swept={"optim.lr"}) == base


def test_the_swept_keys_are_read_from_the_sweeps_multirun_yaml(tmp_path):
    from omegaconf import OmegaConf

    from trainers.train import swept_keys

    assert swept_keys(tmp_path) is None  # no multirun.yaml (another sweeper): every override counts
    OmegaConf.save(OmegaConf.create({"hydra": {
        "overrides": {"task": ["object=bop", "object.obj_id=1,2,3", "trainer=gpu", "+data.augment.reshift=true,false",
                               "optim.lr=range(1,3)", "data.backgrounds.folder=/voc"]},
        "sweeper": {"params": {"loss.code_weight": "0.1,0.2"}}}}), tmp_path / "multirun.yaml")
    assert swept_keys(tmp_path) == {"object.obj_id", "data.augment.reshift", "optim.lr", "loss.code_weight"}


@pytest.mark.slow
def test_a_sweep_over_a_training_key_keeps_every_job_s_encoder(tmp_path):
    cmd = [sys.executable, "-m", "trainers.train", "-m", "preset=smoke", f"paths.outputs={tmp_path}",
           "optim.lr=1e-3,2e-3", "trainer.max_steps=2", "trainer.val_check_interval=2", "codebook.build=false",
           "data.batch_size=4", f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, timeout=600)
    folders = sorted((tmp_path / "models" / "default" / "smoke").iterdir())
    assert [f.name for f in folders] == ["optim.lr=0.001", "optim.lr=0.002"]  # only the swept key names them
    keys = {json.loads((f / "metrics.json").read_text())["train_key"] for f in folders}
    assert len(keys) == 2 and all((f / "encoder.pt").is_file() for f in folders)
    # each job's manifest fingerprints the config Hydra saved (its own models folder is set after), so
    # trainers.compare does not take the jobs for stale
    from omegaconf import OmegaConf

    from trainers.jobs import MANIFEST, config_hash

    manifests = sorted((tmp_path / "sweep").rglob(MANIFEST))
    assert len(manifests) == 2
    for manifest in manifests:
        saved = OmegaConf.load(manifest.parent / ".hydra" / "config.yaml")
        assert json.loads(manifest.read_text())["config_hash"] == config_hash(saved)


def test_hyper_parameters_are_plain_python_so_checkpoints_load_weights_only():
    from omegaconf import ListConfig

    from rbpf.objects import default_object
    from trainers.train import build_module

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["preset=cpu"])  # code_zoom is a list in the cpu preset
    module = build_module(cfg, default_object())
    assert cfg.loss.code_zoom is not None
    flat = [v for v in module.hparams.values()] + list(module.hparams.get("model", {}).values())
    assert not any(isinstance(v, ListConfig) for v in flat)


def test_a_config_saved_before_the_newer_options_builds_the_training_from_before_them():
    from omegaconf import open_dict

    from rbpf.objects import default_object
    from trainers.train import _NEUTRAL, build_module

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["preset=cpu"])
    now = build_module(cfg, default_object()).hparams
    assert (now.code_hard_share, now.code_wrong_scale) == (0.5, [0.1, 0.4])  # the cpu preset's own values
    with open_dict(cfg):
        for *parents, leaf in _NEUTRAL:
            if parents[0] != "data":
                del cfg[parents[0]][leaf]
    old = build_module(cfg, default_object()).hparams
    assert (old.code_hard_share, old.code_queue, old.code_wrong_scale, old.model["antialias"]) == (1.0, 0, None, False)
