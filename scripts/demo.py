"""``make demo``: the whole chain at small scale on the embedded procedural default.

Stages (each one a command a user can also run by hand; the exact commands are printed):

1. data      objects -> scenes -> views -> SimKinect-noisy frames   (python -m data generate)
2. train     FFB6D-8OBB tiny on the demo train scenes               (python -m posenet fit)
3. predict   predicted and GT-segmentation detections on test views (python -m posenet predict)
4. evaluate  mAP table, exact and NOCS-compatible 3D IoU            (python -m posenet evaluate)
5. export    a self-contained inference bundle                      (python -m posenet export)
6. recon     twins of the test scenes from the top-down view        (python -m recon)
7. grasp     every object of one test scene via its twin, trajectory transfer (python -m grasp benchmark)
8. baseline  the same grasps via the plane-based baseline twin on GT segmentation (thesis 3.2.1),
             for comparison: it separates what the short-trained network costs from the rest
9. shipped   the model shipped under models/ (trained on the benchmark scenes) on the same
             test views: mAP, twins and the same grasps (python -m posenet infer / evaluate,
             python -m recon, python -m grasp benchmark), beside the demo's own network
10. report   outputs/demo/REPORT.md with the tables and pictures

The demo's objects and scenes come from seed 1 (``configs/data/demo.yaml``); the shipped
model was trained on seed-0 objects of the train split and seed-0 train scenes, so every
object and scene of the demo is new to it.

Rerunning skips finished stages (each leaves a marker under ``<out>/.done/``); an
interrupted stage resumes where its command resumes (generation, training from
``last.ckpt``, the grasp benchmark's JSONL).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from data.typed_config import add_config_arguments, from_dict, parse_config, read_yaml

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class DemoConfig:
    """``configs/demo.yaml``."""

    out: str = "outputs/demo"
    data_config: str = "configs/data/demo.yaml"
    posenet_config: str = "configs/posenet/tiny.yaml"
    recon_config: str = "configs/recon/default.yaml"
    grasp_config: str = "configs/grasp/default.yaml"
    train_minutes: float = 10.0
    train_epochs: int = 30
    grasp_scenes: int = 1
    baseline: bool = True
    shipped_model: str | None = "ffb6d_8obb_tabletop"
    overrides: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str) -> DemoConfig:
        """Read ``configs/demo.yaml`` (unknown keys and wrong types are errors naming the key)."""
        return from_dict(cls, read_yaml(path, "demo config"), str(path))


class Demo:
    def __init__(self, cfg: DemoConfig) -> None:
        self.cfg = cfg
        self.out = ROOT / cfg.out
        self.done_dir = self.out / ".done"
        self.done_dir.mkdir(parents=True, exist_ok=True)
        self.times: dict[str, float] = {}  # stage -> seconds, whichever run did it
        self.reused: set[str] = set()  # stages finished by an earlier run
        self.env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE"),
                    "PYTHONUNBUFFERED": "1"}

    # ------------------------------------------------------------------ helpers
    @property
    def dataset(self) -> Path:
        return self.out / "dataset"

    def run(self, name: str, cmd: list[str]) -> None:
        print(f"\n[demo] {name}: {' '.join(shlex.quote(c) for c in cmd)}", flush=True)
        subprocess.run(cmd, cwd=ROOT, env=self.env, check=True)

    def stage(self, name: str, fn) -> None:
        marker = self.done_dir / name
        if marker.exists():
            print(f"[demo] {name}: done earlier, skipped ({marker.relative_to(ROOT)})", flush=True)
            self.times[name] = json.loads(marker.read_text()).get("seconds", 0.0)
            self.reused.add(name)
            return
        t0 = time.perf_counter()
        print(f"\n[demo] ==== stage {name} ====", flush=True)
        fn()
        dt = time.perf_counter() - t0
        self.times[name] = dt
        marker.write_text(json.dumps({"seconds": dt}))

    def py(self, *args: str) -> list[str]:
        return [sys.executable, "-m", *args]

    # ------------------------------------------------------------------ stages
    def data(self) -> None:
        self.run("data", self.py("data", "generate", "--config", self.cfg.data_config, "--out", str(self.dataset)))

    def posenet_args(self) -> list[str]:
        pn = self.out / "posenet"
        return [
            "--config", self.cfg.posenet_config,
            "--data.train_root", str(self.dataset / "train"),
            "--data.val_root", str(self.dataset / "test"),
            "--data.test_root", str(self.dataset / "test"),
            "--trainer.default_root_dir", str(pn),
            "--trainer.logger.init_args.save_dir", str(pn),
            "--checkpoint.dirpath", str(pn / "checkpoints"),
            "--results.output_dir", str(pn / "predictions"),
        ]

    def train(self) -> None:
        minutes = self.cfg.train_minutes
        max_time = f"00:{int(minutes // 60):02d}:{int(minutes % 60):02d}:{int(round(minutes % 1 * 60)):02d}"
        cmd = self.py("posenet", "fit", *self.posenet_args(), "--trainer.max_time", max_time,
                      "--trainer.max_epochs", str(self.cfg.train_epochs), "--trainer.limit_val_batches", "1.0")
        if (self.out / "posenet" / "checkpoints" / "last.ckpt").exists():
            cmd += ["--ckpt_path", "last"]
        self.run("train", cmd)

    @property
    def ckpt(self) -> Path:
        return self.out / "posenet" / "checkpoints" / "last.ckpt"

    def predict(self) -> None:
        self.run("predict", self.py("posenet", "predict", *self.posenet_args(), "--ckpt_path", str(self.ckpt)))

    def evaluate(self) -> None:
        preds = self.out / "posenet" / "predictions"
        for kind in ("pred", "gtseg"):
            if (preds / kind).exists():
                self.run(f"evaluate {kind}", self.py("posenet", "evaluate", str(preds / kind), "--iou", "exact,nocs",
                                                      "--out", str(self.out / "eval" / kind)))

    @property
    def bundle(self) -> Path:
        return self.out / "model.pt"

    def export(self) -> None:
        self.run("export", self.py("posenet", "export", "--ckpt", str(self.ckpt), "--out", str(self.bundle)))

    def recon(self) -> None:
        self.run("recon", self.py("recon", "--frames", str(self.dataset / "test"), "--checkpoint", str(self.bundle),
                                  "--config", self.cfg.recon_config, "--views", "top-down", "--out",
                                  str(self.out / "recon")))

    def grasp_scene_dir(self) -> Path:
        """``<out>/grasp_scenes``: links to the scene specs of the first ``grasp_scenes`` test scenes."""
        scenes = sorted((self.dataset / "test").glob("*/scene.json"))[: self.cfg.grasp_scenes]
        if not scenes:
            raise RuntimeError(f"no test scenes under {self.dataset / 'test'}")
        scene_dir = self.out / "grasp_scenes"
        scene_dir.mkdir(exist_ok=True)
        for s in scenes:  # the benchmark takes a folder of specs: link the chosen ones
            link = scene_dir / f"{s.parent.name}.json"
            if not link.exists():
                link.symlink_to(s.resolve())
        return scene_dir

    def grasp_via(self, name: str, twins: Path, out: Path, *extra: str) -> None:
        self.run(name, self.py("grasp", "benchmark", "--config", self.cfg.grasp_config, "--method", "recon",
                               "--scenes", str(self.grasp_scene_dir()), "--twins", str(twins),
                               "--out", str(out), *extra))

    def grasp(self) -> None:
        self.grasp_via("grasp", self.out / "recon", self.out / "grasp", "--save-trajectories")

    def baseline(self) -> None:
        twins = self.out / "baseline" / "recon"
        self.run("baseline recon", self.py("recon", "--frames", str(self.dataset / "test"), "--oracle",
                                           "--method", "planes", "--no-refine", "--config", self.cfg.recon_config,
                                           "--views", "top-down", "--out", str(twins)))
        self.grasp_via("baseline grasp", twins, self.out / "baseline" / "grasp")

    def shipped(self) -> None:
        """The shipped model through the same evaluation, reconstruction and grasps."""
        from posenet.shipped import resolve_model

        model = str(resolve_model(self.cfg.shipped_model))
        out = self.out / "shipped"
        self.run("shipped infer", self.py("posenet", "infer", "--model", model, "--frames", str(self.dataset / "test"),
                                          "--out", str(out / "predictions" / "pred")))
        self.run("shipped evaluate", self.py("posenet", "evaluate", str(out / "predictions" / "pred"), "--iou",
                                             "exact,nocs", "--out", str(out / "eval" / "pred")))
        self.run("shipped recon", self.py("recon", "--frames", str(self.dataset / "test"), "--checkpoint", model,
                                          "--config", self.cfg.recon_config, "--views", "top-down", "--out",
                                          str(out / "recon")))
        self.grasp_via("shipped grasp", out / "recon", out / "grasp")

    def report(self) -> None:
        from scripts.demo_report import write_report

        path = write_report(self.out, self.bundle, self.dataset, self.times, self.reused)
        print(f"\n[demo] report: {path.relative_to(ROOT)}", flush=True)

    def all(self) -> None:
        stages = ["data", "train", "predict", "evaluate", "export", "recon", "grasp"]
        if self.cfg.baseline:
            stages.append("baseline")
        if self.cfg.shipped_model:
            stages.append("shipped")
        for name in stages:
            self.stage(name, getattr(self, name))
        self.report()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(parser, default="configs/demo.yaml", what="demo config")
    parser.add_argument("--fresh", action="store_true", help="forget finished stages (keeps the data)")
    args, cfg = parse_config(parser, DemoConfig, argv, default="configs/demo.yaml", what="demo config")
    demo = Demo(cfg)
    if args.fresh:
        for m in demo.done_dir.glob("*"):
            if m.name != "data":
                m.unlink()
    demo.all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
