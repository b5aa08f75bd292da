"""The physical refinement's worst case met so far: how long it takes and what it gives up.

Run ``python -m benchmarks.bench_refine``; prints a Markdown section and writes it to
``benchmarks/results/refine.md`` (figures in ``refine.json``).

The scene is ``benchmarks/fixtures/refine_pileup.json``: the twin that ``make demo``'s own
10-minute network made of test scene 1 (seed-1 procedural objects) before refinement,
eleven boxes of 25 to 39 convex collision parts each, several piled into one another. On
that scene the refinement of dfe50cd (no facet cache, no reach bound, no budget) was still
running after 24 minutes inside ``make demo`` and after 5 minutes alone. Rows:

* **default**: :class:`recon.refine.RefineConfig` as shipped (at most ``max_separations``
  separation searches);
* **no budget**: the same with an unlimited budget, so the time the facet cache and the
  reach bound alone give.

Both without the stability simulation (``verify=False``), which is timed elsewhere. The
object database is built on first use (about 25 s).
"""

from __future__ import annotations

from benchmarks.harness import pin_threads

pin_threads()

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks.harness import LoadWatch, machine, write_section  # noqa: E402

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "fixtures" / "refine_pileup.json"
RESULTS = HERE / "results" / "refine.md"


def load_fixture(path: Path = FIXTURE):
    """(spec, scores, database) of the fixture scene; builds its object database if needed."""
    from data.objects.database import THESIS_COUNTS, ObjectDatabase, scale_counts
    from data.paths import object_db_root
    from data.scene_spec import SceneSpec

    doc = json.loads(path.read_text())
    seed, scale = int(doc["object_db"]["seed"]), float(doc["object_db"]["counts_scale"])
    db = ObjectDatabase.ensure(object_db_root(seed=seed, counts_scale=scale), seed=seed,
                               counts=scale_counts(THESIS_COUNTS, scale), progress=False)
    scores = {int(k): float(v) for k, v in doc["scores"].items()}
    return SceneSpec.from_dict(doc["spec"]), scores, db


def run(spec, scores, db, cfg) -> dict:
    from recon.refine import refine_scene

    t0 = time.perf_counter()
    _, report = refine_scene(spec, db, cfg, scores)
    seconds = time.perf_counter() - t0
    return {"seconds": round(seconds, 1), "separations": report.separations, "sweeps": report.iterations,
            "shrink_rounds": report.shrink_rounds, "dropped": sum(o.dropped for o in report.objects),
            "resolved": report.resolved, "max_push_mm": round(1000 * max(o.in_plane_m for o in report.objects), 1),
            "min_scale": round(min(o.scale_factor for o in report.objects), 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--no-unlimited", action="store_true", help="skip the row without a budget (about 4 minutes)")
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)

    from recon.refine import RefineConfig

    spec, scores, db = load_fixture()
    base = RefineConfig(verify=False)
    rows = [("default", base)]
    if not args.no_unlimited:
        rows.append(("no budget", replace(base, max_separations=10**9)))
    results = {}
    with LoadWatch() as load:
        for name, cfg in rows:
            results[name] = run(spec, scores, db, cfg)
            print(name, results[name], flush=True)

    lines = [
        "## Physical refinement, worst case (`python -m benchmarks.bench_refine`)",
        "",
        f"Machine: {machine('numpy', 'scipy')}; {load}.",
        "",
        f"Scene: `benchmarks/fixtures/refine_pileup.json`, {len(spec.objects)} objects that `make demo`'s own "
        "10-minute network piled into each other (test scene 1). The refinement before the facet cache, "
        "the reach bound and the budget (dfe50cd) had not finished it after 24 minutes inside `make demo` "
        "(a `gdb` backtrace showed it in `separating_translation`) nor after 5 minutes alone (`timeout 300`).",
        "",
        "| row | seconds | separation searches | sweeps | shrink rounds | objects dropped | largest push (mm) | smallest scale |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        lines.append(f"| {name} | {r['seconds']} | {r['separations']} | {r['sweeps']} | {r['shrink_rounds']} | "
                     f"{r['dropped']} | {r['max_push_mm']} | {r['min_scale']} |")
    lines += ["", f"Budget: `RefineConfig.max_separations` = {base.max_separations}. Every row ends free of "
              "interpenetration (`resolved`): " + ", ".join(f"{n} {r['resolved']}" for n, r in results.items()) + "."]
    text = "\n".join(lines)
    print(text)
    write_section(args.out, text, {"section": "refine", "scene": FIXTURE.name, "machine": machine("numpy", "scipy"),
                                   "load": load.as_dict(), "rows": results,
                                   "max_separations": base.max_separations})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
