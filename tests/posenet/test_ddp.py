"""DDP: two CPU processes (gloo) train a few steps; the pose mAP is synchronised.

The trainer is started in a subprocess running a small script, because Lightning's ``ddp``
strategy launches the other ranks by re-running the current command.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from posenet.metrics import FrameResult, compute_pose_map_modes
from posenet.metrics.tables import reported_values

pytestmark = [pytest.mark.ddp, pytest.mark.slow, pytest.mark.render]

SCRIPT = textwrap.dedent(
    """
    import json, os, sys
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import lightning as L
    import torch

    from data.datamodule import PoseDataModule
    from posenet.module import PoseModule
    from posenet.network import FFB6DConfig

    root, out = sys.argv[1], sys.argv[2]
    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False  # faster at this tiny input size on a CPU (see test_learning)
    L.seed_everything(0)
    dm = PoseDataModule(train_root=f"{root}/train", val_root=f"{root}/train", image_size=(80, 60), n_points=1024,
                        batch_size=2, eval_batch_size=2, num_workers=0, depth="clean", eval_depth="clean")
    module = PoseModule(network=FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024),
                        lr_schedule="constant", eval_iou_modes=["exact", "nocs"])

    class Dump(L.Callback):
        # Callbacks' epoch-end hooks run before the module's, which computes (and syncs).
        def on_validation_epoch_end(self, trainer, pl_module):
            self.local, self.synced = {}, {}
            for k in ("val", "val_gtseg"):
                metric = pl_module.metrics[k]
                self.local[k] = [f.to_json_dict() for f in metric.frames()]
                metric.sync()  # the gather compute() does
                self.synced[k] = [f.to_json_dict() for f in metric.frames()]
                metric.unsync()

        def on_validation_end(self, trainer, pl_module):
            with open(os.path.join(out, f"rank{trainer.global_rank}.json"), "w") as f:
                json.dump({"world": trainer.world_size, "steps": trainer.global_step,
                           "values": pl_module.pose_map_values, "local": self.local, "synced": self.synced}, f)

    trainer = L.Trainer(accelerator="cpu", devices=2, strategy="ddp", max_epochs=2, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        num_sanity_val_steps=0, callbacks=[Dump()])
    trainer.fit(module, dm)
    """
)


def test_two_gloo_ranks_report_the_same_map_over_the_union_of_their_frames(tiny_dataset, tmp_path):
    script = tmp_path / "ddp_fit.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    env.pop("LOCAL_RANK", None)
    res = subprocess.run([sys.executable, str(script), str(tiny_dataset), str(tmp_path)], capture_output=True,
                         text=True, timeout=600, env=env, cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0, res.stderr[-4000:]
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["world"] for r in ranks] == [2, 2]
    assert ranks[0]["steps"] == ranks[1]["steps"] == 4  # 8 frames / (2 ranks x 2) x 2 epochs
    for key in ("val", "val_gtseg"):
        assert ranks[0]["values"][key] == ranks[1]["values"][key]  # bitwise the same on both ranks
        local = [[FrameResult.from_nocs_dict(d) for d in r["local"][key]] for r in ranks]
        # The metric keeps no frame ids: tell frames apart by their ground-truth poses.
        keys = {np.round(f.gt_RTs, 6).tobytes() for part in local for f in part}
        assert len(local[0]) == len(local[1]) == 4 and len(keys) == 8  # disjoint halves of the 8 frames
        # Both ranks' metric states, gathered, are rank 0's frames then rank 1's, with their detections.
        for r in ranks:
            assert r["synced"][key] == ranks[0]["local"][key] + ranks[1]["local"][key]
        union = compute_pose_map_modes(local[0] + local[1], iou_modes=("exact", "nocs"), class_ids=(1, 2, 4, 6))
        expected = {f"{mode}/{k}": v for mode, res in union.items() for k, v in reported_values(res).items()}
        assert ranks[0]["values"][key] == pytest.approx(expected, abs=1e-12)
