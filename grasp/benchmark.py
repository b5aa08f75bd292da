"""The grasp benchmark: every object of every scene is the target once.

``python -m grasp benchmark --config configs/grasp/default.yaml --method oracle --scenes
cache/datasets/bench --out cache/grasp/oracle`` (see :mod:`grasp.__main__`), or
:func:`run_benchmark` from Python.

* Scenes are :class:`~data.scene_spec.SceneSpec` JSON files: a folder (its
  ``grasp/*/scene.json``, else ``*/scene.json``, else ``*.json``), a glob, or a list of paths.
  For ``recon`` the twins are ``<twins>/<scene_id>.json`` or ``<twins>/<scene_id>/scene.json``.
* Each attempt runs in a freshly loaded world and appends one JSON line (a
  :class:`~grasp.success.GraspOutcome` plus the run's key) to ``<out>/attempts.jsonl``,
  flushed at once; a rerun skips the attempts already there, so a killed run resumes.
  An exception inside an attempt is recorded as ``crashed`` with its traceback and the
  run goes on. Lines written with a different configuration are refused.
* ``<out>/summary.md`` and ``<out>/summary.json``: success rate overall and per category,
  failure reasons, seconds per attempt (mean, median).

Configuration: ``configs/grasp/*.yaml`` -> :class:`~grasp.config.GraspConfig`
(:func:`grasp.config.load_config`); the methods are :data:`grasp.config.METHODS`.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import statistics
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from data.atomic import write_json_atomic, write_text_atomic
from data.scene_spec import SceneSpec
from grasp.config import (  # config_from_dict: tests/grasp/test_benchmark.py imports it from here
    METHODS,
    NOISY_METHODS,
    GraspConfig,
    config_from_dict,  # noqa: F401
    load_config,
)
from grasp.joint_commands import JointTrajectory
from grasp.success import CRASHED, FAILURE_REASONS, GraspOutcome

# ============================================================================ inputs


def find_scenes(scenes: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Scene spec files of a folder, a glob pattern or a list of paths (sorted, unique)."""
    if isinstance(scenes, str | os.PathLike):
        p = Path(scenes)
        if p.is_dir():
            for pattern in ("grasp/*/scene.json", "*/scene.json", "*.json"):
                found = sorted(p.glob(pattern))
                if found:
                    return found
            raise FileNotFoundError(f"no scene specs in {p} (looked for grasp/*/scene.json, */scene.json, *.json)")
        if p.is_file():
            return [p]
        found = sorted(Path(f) for f in glob.glob(str(scenes)))
        if not found:
            raise FileNotFoundError(f"no scene specs match {scenes!r}")
        return found
    paths = [Path(s) for s in scenes]
    missing = [str(s) for s in paths if not s.is_file()]
    if missing:
        raise FileNotFoundError(f"scene specs not found: {missing}")
    return sorted(set(paths))


def find_twin(twins: str | os.PathLike[str], scene_id: str) -> Path:
    """``<twins>/<scene_id>.json`` or ``<twins>/<scene_id>/scene.json``."""
    root = Path(twins)
    for p in (root / f"{scene_id}.json", root / scene_id / "scene.json"):
        if p.is_file():
            return p
    raise FileNotFoundError(f"no reconstructed twin of scene {scene_id!r} in {root} "
                            f"(expected {scene_id}.json or {scene_id}/scene.json)")


class DatabaseResolver:
    """Opens (once) the object database a spec names: ``objects`` if given, else the
    spec's ``object_db`` as a path, else ``<cache>/objects/<object_db>``."""

    def __init__(self, objects: str | os.PathLike[str] | None = None):
        self.objects = None if objects is None else Path(objects)
        self._open: dict[Path, Any] = {}

    def __call__(self, spec: SceneSpec):
        from data.objects.database import ObjectDatabase
        from data.paths import cache_dir

        if self.objects is not None:
            root = self.objects
        elif spec.object_db and Path(spec.object_db).is_dir():
            root = Path(spec.object_db)
        elif spec.object_db:
            root = cache_dir() / "objects" / spec.object_db
        else:
            raise ValueError(f"scene {spec.scene_id} names no object database (object_db is empty): pass objects=")
        root = root.resolve()
        if root not in self._open:
            self._open[root] = ObjectDatabase.open(root)
        db = self._open[root]
        if self.objects is None and spec.object_db and not Path(spec.object_db).is_dir() and db.id != spec.object_db:
            raise ValueError(f"scene {spec.scene_id} names object database {spec.object_db!r}, but {root} holds "
                             f"{db.id!r}: pass objects= (--objects) with the database the scene was made from")
        return self._open[root]


# ============================================================================ one attempt


def run_attempt(spec: SceneSpec, target_id: int, method: str, config: GraspConfig, db: Any,
                twin: SceneSpec | None = None, twin_db: Any = None,
                assets: Any = None) -> tuple[GraspOutcome, JointTrajectory | None]:
    """One attempt of ``method`` on ``spec``'s object ``target_id``; never raises for a
    failure inside the attempt (it becomes reason ``crashed`` with the traceback)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "recon" and twin is None:
        raise ValueError(f"method 'recon' needs the twin of scene {spec.scene_id}")
    t0 = time.perf_counter()
    try:
        if method == "oracle":
            from grasp.transfer import run_oracle

            result = run_oracle(spec, db, target_id, config, assets)
        elif method == "recon":
            from grasp.transfer import run_recon

            result = run_recon(spec, twin, db, target_id, config, twin_db, assets)
        elif method == "antipodal":
            from grasp.baselines.antipodal_explore import run_antipodal

            result = run_antipodal(spec, db, target_id, config, assets)
        elif method == "cgn":
            from grasp.baselines.cgn.method import run_cgn

            result = run_cgn(spec, db, target_id, config, assets)
        else:
            from grasp.baselines.active_explore import run_explore

            result = run_explore(spec, db, target_id, config, assets)
        outcome, commands = result.outcome, result.commands
    except Exception as e:  # a crash of one attempt must not end the benchmark
        obj = next((o for o in spec.objects if o.instance_id == target_id), None)
        outcome = GraspOutcome(scene_id=spec.scene_id, target_id=target_id,
                               category=obj.category if obj is not None else "?", method=method)
        outcome.fail(CRASHED, f"{type(e).__name__}: {e}")
        outcome.traceback = traceback.format_exc()
        commands = None
    outcome.wall_s = time.perf_counter() - t0
    return outcome, commands


# ============================================================================ the summary


@dataclass
class BenchmarkSummary:
    """Aggregate of the attempts of one run (see :meth:`to_markdown`)."""

    method: str
    variant: dict[str, Any]
    n_scenes: int
    n_attempts: int
    n_success: int
    per_category: dict[str, dict[str, float]]
    reasons: dict[str, int]
    mean_s: float
    median_s: float
    config_digest: str = ""

    @property
    def success_rate(self) -> float:
        return self.n_success / self.n_attempts if self.n_attempts else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["success_rate"] = self.success_rate
        return d

    @classmethod
    def from_outcomes(cls, outcomes: Iterable[GraspOutcome], method: str, variant: dict[str, Any],
                      digest: str = "") -> BenchmarkSummary:
        rows = list(outcomes)
        cats: dict[str, dict[str, float]] = {}
        for o in rows:
            c = cats.setdefault(o.category, {"attempts": 0, "success": 0})
            c["attempts"] += 1
            c["success"] += int(o.success)
        for c in cats.values():
            c["rate"] = c["success"] / c["attempts"]
        reasons = {r: 0 for r in FAILURE_REASONS}
        for o in rows:
            if not o.success:
                reasons[o.reason or CRASHED] += 1
        times = [o.wall_s for o in rows]
        return cls(method, dict(variant), len({o.scene_id for o in rows}), len(rows), sum(o.success for o in rows),
                   dict(sorted(cats.items())), {k: v for k, v in reasons.items() if v},
                   statistics.fmean(times) if times else 0.0, statistics.median(times) if times else 0.0, digest)

    def to_markdown(self) -> str:
        v = ", ".join(f"{k} {val}" for k, val in self.variant.items())
        lines = [f"## Grasp benchmark: {self.method} ({v})", "",
                 f"{self.n_attempts} attempts on {self.n_scenes} scenes; config {self.config_digest}", "",
                 "| category | attempts | success | rate |", "| --- | ---: | ---: | ---: |"]
        for cat, c in self.per_category.items():
            lines.append(f"| {cat} | {int(c['attempts'])} | {int(c['success'])} | {100 * c['rate']:.1f}% |")
        lines.append(f"| **all** | {self.n_attempts} | {self.n_success} | **{100 * self.success_rate:.1f}%** |")
        lines += ["", "| failure reason | attempts |", "| --- | ---: |"]
        lines += [f"| {r} | {n} |" for r, n in self.reasons.items()] or ["| (none) | 0 |"]
        lines += ["", f"Seconds per attempt: mean {self.mean_s:.2f}, median {self.median_s:.2f}.", ""]
        return "\n".join(lines)


# ============================================================================ the run


def _attempt_key(scene_id: str, target_id: int, variant: dict[str, Any]) -> str:
    return json.dumps([scene_id, int(target_id), variant], sort_keys=True)


def read_attempts(path: str | os.PathLike[str], repair: bool = False) -> list[dict[str, Any]]:
    """The JSON lines of an attempts file. A torn last line (the writer was killed) is
    ignored, and with ``repair`` cut from the file, so that appending can go on."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    text = path.read_text()
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if k != len(lines) - 1:
                raise ValueError(f"{path}: line {k + 1} is not valid JSON") from None
            if repair:  # the run was killed while writing it: that attempt is redone
                write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))
    return rows


def _append_line(path: Path, row: dict[str, Any]) -> None:
    from data.atomic import json_default

    text = json.dumps(row, default=json_default)
    with open(path, "ab") as f:
        f.write(text.encode() + b"\n")
        f.flush()
        os.fsync(f.fileno())


def run_benchmark(scene_paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], method: str,
                  config: GraspConfig | str | os.PathLike[str], out_dir: str | os.PathLike[str],
                  twins: str | os.PathLike[str] | None = None, progress: bool = True, *,
                  limit: int | None = None, objects: str | os.PathLike[str] | None = None,
                  save_trajectories: bool = False) -> BenchmarkSummary:
    """Run (or resume) ``method`` on every object of every scene; write the outputs in ``out_dir``.

    ``config`` a :class:`GraspConfig` or a YAML path; ``twins`` the folder of reconstructed
    specs (``recon``); ``limit`` the first N scenes only; ``objects`` the object database
    (default: each spec's ``object_db``); ``save_trajectories`` writes each attempt's
    commands to ``<out>/trajectories/<scene_id>_<target_id>.json``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "recon" and twins is None:
        raise ValueError("method 'recon' needs the folder of reconstructed twins (twins=...)")
    cfg = config if isinstance(config, GraspConfig) else load_config(config)
    paths = find_scenes(scene_paths)
    if limit is not None:
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        paths = paths[:limit]
    specs = [SceneSpec.load(p) for p in paths]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    attempts_file = out / "attempts.jsonl"
    digest = cfg.digest(method)
    variant: dict[str, Any] = {"method": method, "cost": cfg.antipodal.cost}
    if method in NOISY_METHODS:
        variant["noisy_depth"] = cfg.explore.noisy_depth
    existing = read_attempts(attempts_file, repair=True)
    for row in existing:
        if row.get("variant") == variant and row.get("config_digest") != digest:
            raise ValueError(f"{attempts_file} holds {method} attempts made with another configuration "
                             f"(digest {row.get('config_digest')}, now {digest}); use another output folder")
    done = {_attempt_key(r["outcome"]["scene_id"], r["outcome"]["target_id"], r["variant"]) for r in existing}
    write_json_atomic(out / f"config_{digest}.json", cfg.to_dict())

    todo = [(spec, o.instance_id) for spec in specs for o in spec.objects
            if _attempt_key(spec.scene_id, o.instance_id, variant) not in done]
    resolve = DatabaseResolver(objects)
    twin_specs: dict[str, SceneSpec] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        total = sum(len(s.objects) for s in specs)
        bar = tqdm(total=total, initial=total - len(todo), desc=f"grasp {method}", unit="attempt")
    from grasp.panda_assets import PandaAssets

    assets = PandaAssets.ensure(cfg.world.robot.tcp_offset)
    try:
        for spec, target_id in todo:
            twin = twin_db = None
            if method == "recon":
                if spec.scene_id not in twin_specs:
                    twin_specs[spec.scene_id] = SceneSpec.load(find_twin(twins, spec.scene_id))  # type: ignore[arg-type]
                twin = twin_specs[spec.scene_id]
                twin_db = resolve(twin)
            outcome, commands = run_attempt(spec, target_id, method, cfg, resolve(spec), twin, twin_db, assets)
            if save_trajectories and commands is not None:
                commands.save(out / "trajectories" / f"{spec.scene_id}_{target_id}.json")
            _append_line(attempts_file, {"variant": variant, "config_digest": digest, "outcome": outcome.to_dict()})
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{spec.scene_id}#{target_id} {'ok' if outcome.success else outcome.reason}")
    finally:
        if bar is not None:
            bar.close()
    return summarise(out, method, variant, digest, {s.scene_id for s in specs})


def summarise(out_dir: str | os.PathLike[str], method: str, variant: dict[str, Any], digest: str = "",
              scene_ids: set[str] | None = None) -> BenchmarkSummary:
    """Summarise the attempts of ``variant`` in ``out_dir`` and write ``summary.md`` / ``summary.json``."""
    out = Path(out_dir)
    rows = [r for r in read_attempts(out / "attempts.jsonl") if r.get("variant") == variant]
    outcomes = [GraspOutcome.from_dict(r["outcome"]) for r in rows
                if scene_ids is None or r["outcome"]["scene_id"] in scene_ids]
    summary = BenchmarkSummary.from_outcomes(outcomes, method, variant, digest)
    write_json_atomic(out / "summary.json", summary.to_dict())
    write_text_atomic(out / "summary.md", summary.to_markdown())
    return summary
