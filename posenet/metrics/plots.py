"""PNG plots of AP against each threshold, one curve per class plus the mean (as NOCS draws).

* ``<prefix>iou_ap.png``: AP against the 3D IoU threshold.
* ``<prefix>degree_ap.png``: pose AP against the rotation threshold, translation unrestricted
  (the largest cm threshold of the grid, 100 cm by default).
* ``<prefix>shift_ap.png``: pose AP against the translation threshold, rotation unrestricted
  (the largest degree threshold, 360 by default).

Figures are drawn on matplotlib's Agg canvas directly (no pyplot state, no display needed);
files are written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from data.atomic import write_atomic
from posenet.metrics.protocol import PoseMAPResult
from posenet.metrics.tables import class_label


def plot_ap_curves(result: PoseMAPResult, out_dir: str | os.PathLike[str], prefix: str = "") -> list[Path]:
    """Write the three plots of ``result`` into ``out_dir``; returns their paths."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    d_any = int(np.argmax(result.degree_thresholds))
    s_any = int(np.argmax(result.shift_thresholds))
    d_keep = np.arange(len(result.degree_thresholds)) != d_any
    s_keep = np.arange(len(result.shift_thresholds)) != s_any
    if not d_keep.any():
        d_keep[:] = True
    if not s_keep.any():
        s_keep[:] = True
    panels = [
        ("iou_ap.png", "3D IoU threshold", result.iou_thresholds, result.iou_ap, result.mean_iou_ap),
        (
            "degree_ap.png",
            f"rotation threshold / degree (translation <= {result.shift_thresholds[s_any]:g} cm)",
            result.degree_thresholds[d_keep],
            result.pose_ap[:, d_keep, s_any],
            result.mean_pose_ap[d_keep, s_any],
        ),
        (
            "shift_ap.png",
            f"translation threshold / cm (rotation <= {result.degree_thresholds[d_any]:g} degree)",
            result.shift_thresholds[s_keep],
            result.pose_ap[:, d_any, s_keep],
            result.mean_pose_ap[d_any, s_keep],
        ),
    ]
    paths = []
    for name, xlabel, x, per_class, mean in panels:
        fig = Figure(figsize=(6.4, 4.4))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(111)
        for i, c in enumerate(result.class_ids):
            if result.num_gt[i] > 0:
                ax.plot(x, per_class[i], label=class_label(c), linewidth=1.2)
        ax.plot(x, mean, label="mean", color="black", linewidth=2.2)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("AP")
        ax.set_ylim(0.0, 1.05)
        ax.set_title(f"{result.iou_mode} IoU, {result.num_frames} frames")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        fig.tight_layout()
        path = out_dir / f"{prefix}{name}"
        write_atomic(path, lambda tmp, fig=fig: fig.savefig(tmp, format="png", dpi=110))
        paths.append(path)
    return paths
