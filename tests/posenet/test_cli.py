"""``python -m posenet``: the config files (as PoseCLI parses them), fast_dev_run of each, predict -> evaluate, resume."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import types
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml
from lightning.pytorch.accelerators import CPUAccelerator
from lightning.pytorch.callbacks import ModelCheckpoint, Timer
from lightning.pytorch.loggers import TensorBoardLogger

from data.datamodule import PoseDataModule
from posenet.__main__ import main as posenet_main
from posenet.checkpoints import LastCheckpoint
from posenet.cli import LoggedLearningRate, PoseCLI
from posenet.module import PoseModule
from posenet.network import FFB6DConfig

REPO = Path(__file__).resolve().parents[2]
CONFIGS = sorted((REPO / "configs" / "posenet").glob("*.yaml"))
# Small enough that one training step plus a validation batch takes a few seconds on a CPU.
FAST_NET = FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024)


def load(name: str) -> dict:
    return yaml.safe_load((REPO / "configs" / "posenet" / name).read_text())


class ParsedCLI(PoseCLI):
    """``PoseCLI`` that parses a config and builds what ``fit`` would build from it (model,
    data module, callbacks, logger), all but the Trainer (cluster.yaml asks for 2 nodes of 4
    GPUs): the Trainer's arguments and callbacks are kept instead."""

    def _instantiate_trainer(self, config: dict, callbacks: list) -> None:
        self.trainer_config, self.trainer_callbacks = config, callbacks
        return None


@pytest.fixture(scope="module")
def parsed(tmp_path_factory):
    """``parsed(name)``: the :class:`ParsedCLI` of ``configs/posenet/<name>``, parsed once per
    module, in a temporary working folder (the configs name ./outputs paths)."""
    cache: dict[str, ParsedCLI] = {}
    cwd = tmp_path_factory.mktemp("parsed")

    def get(name: str) -> ParsedCLI:
        if name not in cache:
            with pytest.MonkeyPatch.context() as mp:
                mp.chdir(cwd)
                cache[name] = ParsedCLI(args=["--config", str(REPO / "configs" / "posenet" / name)], run=False)
        return cache[name]

    return get


def callback(cli: ParsedCLI, cls: type):
    (found,) = [c for c in cli.trainer_callbacks if type(c) is cls]
    return found


def schedule(module: PoseModule, total_steps: int):
    """The CyclicLR that ``configure_optimizers`` builds for a run of ``total_steps`` steps."""
    module._trainer = types.SimpleNamespace(estimated_stepping_batches=total_steps)
    try:
        return module.configure_optimizers()["lr_scheduler"]["scheduler"]
    finally:
        module._trainer = None


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_every_config_parses_to_a_consistent_run(config, parsed):
    """Every config file goes through PoseCLI's parser to a PoseModule and a PoseDataModule whose
    inputs are linked from the network config, and the three checkpoint/LR callbacks."""
    cli = parsed(config.name)
    net = cli.model.network_config
    assert isinstance(cli.model, PoseModule) and isinstance(cli.datamodule, PoseDataModule)
    assert net in (FFB6DConfig.full(), FFB6DConfig.tiny()), config.name
    inputs = cli.datamodule.train_cfg.inputs
    assert (inputs.image_size, inputs.n_points) == ((net.image_width, net.image_height), net.n_points)
    assert cli.datamodule.eval_cfg.inputs.image_size == inputs.image_size
    ckpt = callback(cli, ModelCheckpoint)
    assert (ckpt.monitor, ckpt.mode, ckpt.save_last) == ("val/exact/10deg5cm", "max", False)
    assert callback(cli, LastCheckpoint).dirpath == ckpt.dirpath  # last.ckpt beside the best one
    assert callback(cli, LoggedLearningRate).logging_interval == "step"


@pytest.mark.parametrize("name", ["ffb6d_8obb.yaml", "cluster.yaml", "nocs.yaml"])
def test_the_full_configs_follow_the_thesis_and_ffb6d(name, parsed):
    """FFB6D's network, losses and optimiser: FFB6DConfig.full(), 2 x focal (gamma 2) + L1 key
    points + L1 centres, Adam with CyclicLR triangular 1e-5..1e-3 in three cycles, batch 3."""
    cli = parsed(name)
    m, dm = cli.model, cli.datamodule
    assert m.network_config == FFB6DConfig.full()
    assert (dm.train_cfg.inputs.image_size, dm.train_cfg.inputs.n_points) == ((640, 480), 12800)
    assert m.net.num_parameters() > 30e6  # FFB6D: 33.8 M
    loss = m.loss
    assert (loss.seg_weight, loss.kp_weight, loss.ctr_weight, loss.gamma) == (2.0, 1.0, 1.0, 2.0)
    assert loss.class_weights is None and m.hparams.class_weights is None
    sched = schedule(m, 6000)
    assert isinstance(sched, torch.optim.lr_scheduler.CyclicLR) and sched.mode == "triangular"
    assert (sched.base_lrs, sched.max_lrs) == ([1e-5], [1e-3])
    assert sched.total_size == 2000  # three triangular cycles over the run, as FFB6D
    assert isinstance(sched.optimizer, torch.optim.Adam)
    assert (dm.hparams.batch_size, dm.hparams.eval_batch_size) == (3, 3)
    assert callback(cli, ModelCheckpoint).dirpath.endswith(f"outputs/posenet/{name[:-5]}/checkpoints")
    t = cli.trainer_config
    assert t["max_epochs"] == 25 and t["check_val_every_n_epoch"] == 1
    assert isinstance(t["logger"], TensorBoardLogger)
    if name == "nocs.yaml":  # CAMERA + REAL train, REAL test, six categories, the recorded depth
        assert [Path(r).parts[-2:] for r in dm.hparams.train_root] == [("camera", "train"), ("real", "train")]
        assert Path(dm.hparams.test_root).parts[-2:] == ("real", "test")
        assert m.hparams.eval_class_ids == [1, 2, 3, 4, 5, 6]
        assert (dm.train_cfg.depth, dm.eval_cfg.depth, dm.hparams.trust_pickle) == ("clean", "clean", False)
    else:  # the generated tabletop set, SimKinect depth, the thesis's four categories
        assert dm.hparams.train_root == "cache/datasets/tabletop/train"
        assert dm.hparams.val_root == dm.hparams.test_root == "cache/datasets/tabletop/test"
        assert m.hparams.eval_class_ids == [1, 2, 4, 6]
        assert (dm.train_cfg.depth, dm.eval_cfg.depth) == ("noisy", "noisy")
    if name == "cluster.yaml":  # DDP over SLURM nodes, bf16, synchronised BatchNorm
        assert (t["accelerator"], t["strategy"], t["precision"]) == ("gpu", "ddp", "bf16-mixed")
        assert t["sync_batchnorm"] is True and t["use_distributed_sampler"] is True
        assert t["num_nodes"] >= 2 and t["devices"] >= 1
    else:
        assert (t["devices"], t["precision"], t["strategy"]) == (1, "32-true", "auto")


def test_the_tiny_config_builds_the_cpu_run(parsed, tmp_path, monkeypatch):
    """tiny.yaml: FFB6DConfig.tiny(), a 30-minute, 2-epoch CPU run of two CyclicLR cycles
    (1e-4..3e-3, 310 steps up), inverse-frequency class weights, the bench dataset; its
    Trainer (built for real here) carries the budget, clipping and callbacks."""
    cli = parsed("tiny.yaml")
    m, dm = cli.model, cli.datamodule
    assert m.network_config == FFB6DConfig.tiny()
    assert (dm.train_cfg.inputs.image_size, dm.train_cfg.inputs.n_points) == ((160, 120), 2048)
    assert (m.hparams.class_weights, m.hparams.class_weight_power) == ("inverse_frequency", 0.5)
    sched = schedule(m, 10**9)  # the configured step size, whatever the run length
    assert (sched.base_lrs, sched.max_lrs, sched.total_size) == ([1e-4], [3e-3], 620)
    assert (dm.hparams.batch_size, dm.hparams.num_workers) == (4, 2)
    assert dm.hparams.train_root == "cache/datasets/bench/train"
    assert dm.hparams.val_root == dm.hparams.test_root == "cache/datasets/bench/test"
    assert dm.train_cfg.inputs.foreground_fraction == 0.7 and dm.train_cfg.depth == "noisy"
    assert (dm.train_cfg.augment.colour, dm.train_cfg.augment.roll_deg) == (0.25, 0.0)
    assert dm.eval_cfg.augment == type(dm.eval_cfg.augment)()  # no augmentation at evaluation
    monkeypatch.chdir(tmp_path)
    trainer = PoseCLI._instantiate_trainer(cli, cli.trainer_config, cli.trainer_callbacks)
    assert isinstance(trainer, L.Trainer) and isinstance(trainer.accelerator, CPUAccelerator)
    assert (trainer.max_epochs, trainer.gradient_clip_val, trainer.num_sanity_val_steps) == (2, 10.0, 0)
    assert trainer.precision == "32-true" and trainer.limit_val_batches == 40
    (timer,) = [c for c in trainer.callbacks if isinstance(c, Timer)]
    assert timer.time_remaining() == 30 * 60
    assert trainer.checkpoint_callback is callback(cli, ModelCheckpoint)


def test_shipped_config_is_the_tiny_run_continued():
    """The shipped model's first 1240 steps are the tiny preset's run (benchmarks/BENCHMARKS.md
    reports its step-1240 checkpoint as the 30-minute row), so the two configs may differ
    only in the budget, the epochs, the output paths and the step checkpoint."""
    tiny, shipped = load("tiny.yaml"), load("shipped.yaml")

    def paths_free(cfg):
        cfg = json.loads(json.dumps(cfg).replace("outputs/posenet/shipped", "outputs/posenet/tiny"))
        for key in ("max_time", "max_epochs", "callbacks"):
            cfg["trainer"].pop(key, None)
        return cfg

    assert paths_free(shipped) == paths_free(tiny)
    assert shipped["trainer"]["max_time"] == "00:02:00:00" and shipped["trainer"]["max_epochs"] == 10
    steps_per_epoch = 2480 // tiny["data"]["batch_size"]
    tiny_steps = tiny["trainer"]["max_epochs"] * steps_per_epoch
    assert tiny_steps % (2 * tiny["model"]["cycle_step_size"]) == 0  # both end a cycle, at a low rate
    assert (shipped["trainer"]["max_epochs"] * steps_per_epoch) % (2 * tiny["model"]["cycle_step_size"]) == 0
    (step_ckpt,) = shipped["trainer"]["callbacks"]
    assert step_ckpt["init_args"]["every_n_train_steps"] == tiny_steps


def test_sbatch_launches_the_cluster_config_with_matching_geometry():
    text = (REPO / "scripts" / "slurm" / "train.sbatch").read_text()
    cluster = load("cluster.yaml")["trainer"]
    assert re.search(r"^srun .*python -m posenet fit --config configs/posenet/cluster.yaml", text, re.M)
    assert int(re.search(r"#SBATCH --nodes=(\d+)", text).group(1)) == cluster["num_nodes"]
    assert int(re.search(r"#SBATCH --ntasks-per-node=(\d+)", text).group(1)) == cluster["devices"]
    assert "--ckpt_path last" in text


def overrides(root: Path, net: FFB6DConfig = FAST_NET) -> list[str]:
    """CLI arguments that point a config at the tiny test dataset and shrink it to a CPU."""
    args = [f"--model.network.{k}={json.dumps(v)}" for k, v in net.to_dict().items()]
    args += [
        f"--data.train_root={root / 'train'}",
        f"--data.val_root={root / 'test'}",
        f"--data.test_root={root / 'test'}",
        "--data.num_workers=0",
        "--data.batch_size=2",
        "--data.eval_batch_size=2",
        "--trainer.accelerator=cpu",
        "--trainer.devices=1",
        "--trainer.num_nodes=1",
        "--trainer.strategy=auto",
        "--trainer.sync_batchnorm=false",
        "--trainer.enable_progress_bar=false",
        "--trainer.enable_model_summary=false",
    ]
    return args


pytestmark = pytest.mark.filterwarnings("ignore:LightningCLI's args parameter is intended")


@pytest.mark.render
@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.stem)
def test_every_config_runs_fast_dev_run(config, tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the configs write under ./outputs
    args = ["fit", "--config", str(config), *overrides(tiny_dataset), "--trainer.fast_dev_run=true"]
    if "nocs" in config.stem:  # a list of roots, as CAMERA + REAL
        args.append(f"--data.train_root=[{tiny_dataset / 'train'}, {tiny_dataset / 'test'}]")
    # Precision stays as configured: cluster.yaml's bf16-mixed runs under CPU autocast too.
    cli = PoseCLI(args=args)
    metrics = cli.trainer.callback_metrics
    for name in ("train/loss", "val/loss", "val/exact/10deg5cm", "val/nocs/iou50", "val/gtseg/exact/iou25"):
        assert name in metrics, (config.stem, name)
        assert torch.isfinite(metrics[name]), (config.stem, name)
    assert cli.trainer.global_step == 1
    assert cli.datamodule.train_cfg.inputs.image_size == (80, 60)  # linked from model.network


@pytest.mark.render
@pytest.mark.slow
def test_fit_predict_evaluate_and_resume(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tiny = str(REPO / "configs" / "posenet" / "tiny.yaml")
    ckpts = tmp_path / "ckpts"
    common = [*overrides(tiny_dataset), f"--checkpoint.dirpath={ckpts}", "--trainer.limit_val_batches=1",
              "--trainer.limit_train_batches=2", "--trainer.max_time=null", "--model.cycle_step_size=4",
              "--trainer.max_epochs=10",  # the steps bound these runs, not the config's epoch budget
              "--trainer.log_every_n_steps=1"]
    first = PoseCLI(args=["fit", "--config", tiny, *common, "--trainer.max_steps=2"])
    assert first.trainer.global_step == 2
    last = ckpts / "last.ckpt"
    assert last.is_file() and torch.load(last, weights_only=True)["global_step"] == 2
    # TensorBoard got the learning rate, the losses, the mAP and the box overlays.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(first.trainer.logger.log_dir))
    events.Reload()
    assert {"train/lr", "train/loss_step", "val/exact/10deg5cm", "val/gtseg/nocs/iou25"} <= set(events.Tags()["scalars"])
    assert "val/boxes/0" in events.Tags()["images"]
    common.append("--trainer.logger=false")

    starts = []

    class RecordStart(L.Callback):
        def on_train_start(self, trainer, pl_module):
            starts.append((trainer.global_step, trainer.lr_scheduler_configs[0].scheduler.last_epoch))

    resumed = PoseCLI(args=["fit", "--config", tiny, *common, "--trainer.max_steps=4", "--ckpt_path=last"],
                      trainer_defaults={"callbacks": [RecordStart()]})
    assert starts == [(2, 2)]  # continued at step 2 with the scheduler where it was
    assert resumed.trainer.global_step == 4
    assert torch.load(last, weights_only=True)["global_step"] == 4

    out = tmp_path / "pred"
    PoseCLI(args=["predict", "--config", tiny, *common, f"--ckpt_path={last}", f"--results.output_dir={out}"])
    for variant in ("pred", "gtseg"):
        files = sorted((out / variant).glob("*.json"))
        assert len(files) == 2, variant  # the two test frames
        frame = json.loads(files[0].read_text())
        assert frame["image_id"].startswith("test_") and frame["gt_class_ids"]
    report = tmp_path / "eval"
    assert posenet_main(["evaluate", str(out / "gtseg"), "--iou", "exact,nocs", "--out", str(report)]) == 0
    summary = (report / "summary.md").read_text()
    assert "| exact |" in summary and "| nocs |" in summary and "10°5cm" in summary


def test_python_m_posenet_lists_every_command():
    res = subprocess.run([sys.executable, "-m", "posenet", "--help"], capture_output=True, text=True, cwd=REPO,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    for cmd in ("fit", "validate", "test", "predict", "evaluate", "export"):
        assert cmd in res.stdout
    res = subprocess.run([sys.executable, "-m", "posenet", "fit", "--help"], capture_output=True, text=True,
                         cwd=REPO, timeout=120)
    assert res.returncode == 0 and "--model.network.n_points" in res.stdout and "--checkpoint.monitor" in res.stdout


@pytest.mark.render
@pytest.mark.slow
def test_last_ckpt_is_the_final_state_when_the_score_stops_improving(tiny_dataset, tmp_path, monkeypatch):
    """Lightning's save_last beside a monitor stays at the best step; last_checkpoint does not.

    Three epochs of two steps with an untrained network: the monitored mAP is 0 after every
    epoch, so only the first epoch's checkpoint is ever the best one.
    """
    monkeypatch.chdir(tmp_path)
    tiny = str(REPO / "configs" / "posenet" / "tiny.yaml")
    ckpts = tmp_path / "ckpts"
    cli = PoseCLI(args=["fit", "--config", tiny, *overrides(tiny_dataset), f"--checkpoint.dirpath={ckpts}",
                        "--trainer.limit_val_batches=1", "--trainer.limit_train_batches=2",
                        "--trainer.max_time=null", "--trainer.max_epochs=3", "--model.cycle_step_size=4",
                        "--trainer.logger=false", "--last_checkpoint.every_n_train_steps=0"])
    assert cli.trainer.global_step == 6
    best = [p for p in ckpts.glob("epoch*.ckpt")]
    assert len(best) == 1 and torch.load(best[0], weights_only=True)["global_step"] == 2
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 6
