"""The tabletop prior's sensor gains, measured on training frames (``TabletopPrior.radius_gain``
and ``reach_gain``).

    python -m benchmarks.calibrate_tabletop                    # shipped bundle, bench train frames
    python -m benchmarks.calibrate_tabletop --every 8          # twice the frames

The body fit of :mod:`posenet.tabletop` measures each upright object's widest radius from
its points. A depth sensor rounds silhouettes off (SimKinect's block matching loses a few
pixels at each depth edge), so that radius runs short by a sensor- and size-dependent few
millimetres; and the network's handle reach of a mug runs short too. This script runs a
bundle through :class:`posenet.Predictor` with the prior's gains at 1 (``radius_gain`` empty,
``axis_shift_gain`` 0, ``reach_gain`` 1) on every ``--every``-th training frame (frame
``i`` sampled with seed ``i``; default ``cache/datasets/bench/train``: scenes the test
figures never see), matches each ground-truth object to the detection of its class with
the highest exact 3D IoU, and reports per class the median true / predicted width (z
extent: the body's diameter) and, for mugs with a visible handle, the median true /
predicted handle reach (x minus z extent). Those medians are the gains; the defaults of
``TabletopPrior`` are this script's output for the shipped bundle.

Writes ``benchmarks/results/tabletop_calibration.md`` and ``.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: spinning OpenMP threads on shared cores

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks.harness import cpu_model, load_predictor_and_frames, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", type=Path, default=Path("models/ffb6d_8obb_tabletop.pt"))
    ap.add_argument("--frames", type=Path, default=Path("cache/datasets/bench/train"))
    ap.add_argument("--every", type=int, default=16, help="use every N-th frame (default 16: 155 of 2480)")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--out", type=Path, default=RESULTS / "tabletop_calibration.md")
    args = ap.parse_args(argv)
    if args.every < 1:
        print(f"error: --every must be >= 1, got {args.every}", file=sys.stderr)
        return 2

    import numpy as np
    import torch
    from tqdm import tqdm

    from data.conventions import CATEGORY_NAMES, MUG_CLASS_ID, is_symmetric
    from posenet.diagnostics import best_match, metric_extents
    from posenet.tabletop import TabletopPrior

    torch.set_num_threads(args.threads)
    loaded = load_predictor_and_frames(args.bundle, args.frames)
    if loaded is None:
        return 2
    predictor, frames = loaded
    base = predictor.voting.tabletop or TabletopPrior()
    predictor.voting = replace(predictor.voting, tabletop=replace(base, radius_gain=(), axis_shift_gain=0.0,
                                                                  reach_gain=1.0))
    width: dict[int, list[float]] = {}
    reach: list[float] = []
    indices = range(0, len(frames), args.every)
    for i in tqdm(indices, desc="calibrate", unit="frame"):
        frame = frames[i]
        if frame.depth_noisy is None:
            print(f"error: {frames.refs[i].name}: no SimKinect depth (_depth_noisy.png)", file=sys.stderr)
            return 2
        dets = predictor.predict(frame.rgb, frame.depth_noisy, frame.intrinsics, seed=i, dense=False)
        if not dets:
            continue
        cls = np.array([d.class_id for d in dets])
        sRTs = np.array([d.sRT for d in dets])
        scales = np.array([d.scales for d in dets])
        for g in frame.instances:
            k, _ = best_match(g.class_id, g.sRT, g.scales, is_symmetric(g.class_id, g.handle_visible), cls, sRTs,
                              scales)
            if k < 0:
                continue
            p, t = metric_extents(sRTs[k], scales[k]), metric_extents(g.sRT, g.scales)
            width.setdefault(int(g.class_id), []).append(float(t[2] / p[2]))
            if g.class_id == MUG_CLASS_ID and g.handle_visible and p[0] - p[2] > 1e-4:
                reach.append(float((t[0] - t[2]) / (p[0] - p[2])))

    gains = {CATEGORY_NAMES[c]: round(float(np.median(v)), 3) for c, v in sorted(width.items())}
    reach_gain = round(float(np.median(reach)), 3) if reach else None
    lines = [
        "## Tabletop prior gains, measured (`python -m benchmarks.calibrate_tabletop`)",
        "",
        f"Machine: {cpu_model()}; Python {platform.python_version()}, torch {torch.__version__}. Bundle "
        f"`{args.bundle}`; {len(indices)} frames of `{args.frames}` (every {args.every}th; SimKinect depth), "
        "each through `Predictor.predict` with the prior's gains at 1.",
        "",
        "| class | matched | median true / fitted width (radius_gain) |",
        "|---|---:|---:|",
    ]
    lines += [f"| {CATEGORY_NAMES[c]} | {len(v)} | {np.median(v):.3f} |" for c, v in sorted(width.items())]
    lines += [
        "",
        f"Mugs with a visible handle: {len(reach)}; median true / voted handle reach (reach_gain): "
        + (f"{reach_gain:.3f}." if reach_gain is not None else "none matched."),
        "",
        "`TabletopPrior`'s defaults are these figures for the shipped bundle; `axis_shift_gain` (2) was "
        "chosen on the same frames by the fraction of objects with exact IoU > 0.75.",
    ]
    payload = {"radius_gain": gains, "reach_gain": reach_gain, "frames": len(indices),
               "matched": {CATEGORY_NAMES[c]: len(v) for c, v in width.items()}, "mugs_with_handle": len(reach),
               "bundle": str(args.bundle), "source": str(args.frames), "machine": cpu_model()}
    path = write_section(args.out, "\n".join(lines) + "\n", payload)
    print("\n".join(lines))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
