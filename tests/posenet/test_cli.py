"""``python -m posenet``: the config files, fast_dev_run of each, predict -> evaluate, resume."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml

from posenet.__main__ import main as posenet_main
from posenet.cli import PoseCLI
from posenet.network import FFB6DConfig

REPO = Path(__file__).resolve().parents[2]
CONFIGS = sorted((REPO / "configs" / "posenet").glob("*.yaml"))
# Small enough that one training step plus a validation batch takes a few seconds on a CPU.
FAST_NET = FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024)


def load(name: str) -> dict:
    return yaml.safe_load((REPO / "configs" / "posenet" / name).read_text())


def test_the_four_configs_exist():
    assert {p.name for p in CONFIGS} >= {"ffb6d_8obb.yaml", "nocs.yaml", "tiny.yaml", "cluster.yaml"}


def test_config_values_follow_the_thesis_and_ffb6d():
    tiny = load("tiny.yaml")
    assert FFB6DConfig.from_dict(tiny["model"]["network"]) == FFB6DConfig.tiny()
    assert tiny["trainer"]["accelerator"] == "cpu" and tiny["trainer"]["max_time"] == "00:00:30:00"
    assert tiny["data"]["num_workers"] == 2
    assert tiny["data"]["train_root"] == "cache/datasets/bench/train"
    assert tiny["data"]["val_root"] == tiny["data"]["test_root"] == "cache/datasets/bench/test"
    for name in ("ffb6d_8obb.yaml", "cluster.yaml", "nocs.yaml"):
        cfg = load(name)
        assert FFB6DConfig.from_dict(cfg["model"]["network"]) == FFB6DConfig.full(), name
        m = cfg["model"]
        assert (m["lr_schedule"], m["lr"], m["base_lr"]) == ("cyclic", 1e-3, 1e-5), name
        assert (m["seg_weight"], m["kp_weight"], m["ctr_weight"], m["focal_gamma"]) == (2.0, 1.0, 1.0, 2.0)
        assert cfg["data"]["batch_size"] == 3, name
        assert cfg["checkpoint"]["save_last"] is False and cfg["checkpoint"]["dirpath"]  # last.ckpt: last_checkpoint
    full = load("ffb6d_8obb.yaml")
    assert full["data"]["train_root"] == "cache/datasets/tabletop/train"
    assert full["data"]["test_root"] == "cache/datasets/tabletop/test"
    assert full["data"]["depth"] == "noisy" and full["model"]["eval_class_ids"] == [1, 2, 4, 6]
    nocs = load("nocs.yaml")
    assert len(nocs["data"]["train_root"]) == 2 and "camera" in nocs["data"]["train_root"][0]
    assert "real" in nocs["data"]["train_root"][1] and "real/test" in nocs["data"]["test_root"]
    assert nocs["model"]["eval_class_ids"] == [1, 2, 3, 4, 5, 6] and nocs["data"]["layout"] == "auto"
    cluster = load("cluster.yaml")["trainer"]
    assert cluster["strategy"] == "ddp" and cluster["precision"] == "bf16-mixed"
    assert cluster["sync_batchnorm"] is True and cluster["use_distributed_sampler"] is True
    assert cluster["num_nodes"] >= 2 and cluster["devices"] >= 1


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
    assert shipped["trainer"]["max_time"] == "00:02:00:00" and shipped["trainer"]["max_epochs"] == 6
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
