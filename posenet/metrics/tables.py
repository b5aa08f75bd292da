"""The reported numbers of a pose evaluation and their Markdown / CSV tables.

The reported metrics are those of the thesis's Table 3.2 and its NOCS-era sources, in this
order: IoU25, IoU50, IoU75 (3D IoU AP at 0.25 / 0.5 / 0.75) and 5°2cm, 5°5cm, 10°2cm, 10°5cm,
10°10cm (pose AP within both thresholds). Values are AP in [0, 1]; tables show percent
with one decimal and "-" for an undefined AP (a class without ground truth).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

from data.conventions import CATEGORY_NAMES
from posenet.metrics.protocol import PoseMAPResult


class ReportedMetric(NamedTuple):
    """One reported number: ``key`` for logs and CSV, ``label`` for tables."""

    key: str
    label: str
    iou: float | None = None
    degrees: float | None = None
    cm: float | None = None

    def value(self, result: PoseMAPResult, class_id: int | None = None) -> float:
        """AP of ``result`` at this metric's thresholds (mean over classes if ``class_id`` is None)."""
        if self.iou is not None:
            return result.iou_ap_at(self.iou, class_id)
        return result.pose_ap_at(self.degrees, self.cm, class_id)


REPORTED_METRICS: tuple[ReportedMetric, ...] = (
    ReportedMetric("iou25", "IoU25", iou=0.25),
    ReportedMetric("iou50", "IoU50", iou=0.50),
    ReportedMetric("iou75", "IoU75", iou=0.75),
    ReportedMetric("5deg2cm", "5°2cm", degrees=5, cm=2),
    ReportedMetric("5deg5cm", "5°5cm", degrees=5, cm=5),
    ReportedMetric("10deg2cm", "10°2cm", degrees=10, cm=2),
    ReportedMetric("10deg5cm", "10°5cm", degrees=10, cm=5),
    ReportedMetric("10deg10cm", "10°10cm", degrees=10, cm=10),
)


def reported_values(result: PoseMAPResult, class_id: int | None = None) -> dict[str, float]:
    """``{metric key: AP}`` of the reported metrics, for one class or the mean (None)."""
    return {m.key: m.value(result, class_id) for m in REPORTED_METRICS}


def class_label(class_id: int) -> str:
    """Category name of a class id, or ``class_<id>`` for ids outside NOCS's six."""
    return CATEGORY_NAMES.get(int(class_id), f"class_{int(class_id)}")


def summary_rows(results: Mapping[str, PoseMAPResult]) -> list[dict[str, object]]:
    """One row per IoU mode (as Table 3.2 has one per method): ``{"iou_mode", <keys>...}``."""
    return [{"iou_mode": mode, **reported_values(r)} for mode, r in results.items()]


def per_class_rows(result: PoseMAPResult) -> list[dict[str, object]]:
    """One row per evaluated class, then the mean: ``{"class", "num_gt", "num_pred", <keys>...}``."""
    rows: list[dict[str, object]] = []
    for i, c in enumerate(result.class_ids):
        rows.append(
            {
                "class": class_label(c),
                "num_gt": int(result.num_gt[i]),
                "num_pred": int(result.num_pred[i]),
                **reported_values(result, c),
            }
        )
    rows.append(
        {
            "class": "mean",
            "num_gt": int(sum(result.num_gt)),
            "num_pred": int(sum(result.num_pred)),
            **reported_values(result),
        }
    )
    return rows


def to_markdown(rows: Sequence[Mapping[str, object]], first: str) -> str:
    """Markdown table of ``rows``: column ``first``, any count columns, then the metrics in %."""
    counts = [k for k in ("num_gt", "num_pred") if rows and k in rows[0]]
    header = [first.replace("_", " ")] + [c.replace("num_", "#") for c in counts] + [m.label for m in REPORTED_METRICS]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for row in rows:
        cells = [str(row[first])] + [str(row[c]) for c in counts]
        cells += [_percent(row[m.key]) for m in REPORTED_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_csv(rows: Sequence[Mapping[str, object]], first: str) -> str:
    """CSV of ``rows`` with AP as fractions in [0, 1] (empty cell for undefined)."""
    counts = [k for k in ("num_gt", "num_pred") if rows and k in rows[0]]
    keys = [first] + counts + [m.key for m in REPORTED_METRICS]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(keys)
    for row in rows:
        writer.writerow([_csv_cell(row[k]) for k in keys])
    return buf.getvalue()


def _percent(v: object) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{100.0 * float(v):.1f}"


def _csv_cell(v: object) -> object:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v
