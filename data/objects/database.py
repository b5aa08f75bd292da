"""``ObjectDatabase``: a folder of object models with an ``index.json``.

Layout::

    <root>/index.json                    version, id, seed, counts, source, models (written last)
    <root>/<category>/<model_id>/...     one folder per model (see :mod:`data.objects.model`)

``build_procedural`` is deterministic from its seed (same seed: byte-identical files, any
number of workers), resumable (finished models are kept when their parameters match) and
atomic per model (temporary folder, then rename); ``index.json`` appears only once every
model is in place, so a database with an index is complete.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import shutil
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from data.atomic import write_json_atomic
from data.conventions import TABLETOP_CATEGORIES, category_id
from data.jsonio import read_json
from data.objects.model import ObjectModel

THESIS_COUNTS: dict[str, tuple[int, int]] = {"bottle": (28, 22), "bowl": (121, 41), "can": (76, 32), "mug": (126, 84)}
"""(train, test) model counts of the thesis's SAPIEN dataset (Figure 3.9a)."""

INDEX_VERSION = 1
GENERATOR_VERSION = 5
"""Bumped whenever a generator changes its output, so stale models are rebuilt."""


def _generator(category: str):
    from data.objects import bottle, bowl, can, mug

    return {"bottle": bottle, "bowl": bowl, "can": can, "mug": mug}[category]


def check_counts(counts: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """Validated ``{category: (train, test)}``; ``ValueError`` naming a bad category or count."""
    out = {}
    for cat, c in counts.items():
        if cat not in TABLETOP_CATEGORIES:
            raise ValueError(f"unknown category {cat!r} in counts; expected one of {TABLETOP_CATEGORIES}")
        try:
            train, test = (int(v) for v in c)
        except (TypeError, ValueError):
            raise ValueError(f"counts[{cat!r}] must be (train, test) integers, got {c!r}") from None
        if train < 0 or test < 0:
            raise ValueError(f"counts[{cat!r}] must be non-negative, got {c!r}")
        out[cat] = (train, test)
    return out


def scale_counts(counts: Mapping[str, tuple[int, int]], scale: float) -> dict[str, tuple[int, int]]:
    """Counts multiplied by ``scale`` (at least one model per non-empty split)."""
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"counts scale must be positive, got {scale!r}")
    return {c: tuple(max(1, round(n * scale)) if n else 0 for n in tc) for c, tc in counts.items()}  # type: ignore[misc]


def stratified_split(styles: list[str], n_test: int, rng: np.random.Generator) -> list[str]:
    """'train'/'test' per model, with ``n_test`` test models spread over the styles.

    Each style gets its share of test models (largest remainder), chosen at random within
    the style, so both splits hold every style.
    """
    n = len(styles)
    names = sorted(set(styles))
    members = {s: [i for i in range(n) if styles[i] == s] for s in names}
    quota = {s: n_test * len(members[s]) / n for s in names}
    take = {s: int(math.floor(q)) for s, q in quota.items()}
    rest = n_test - sum(take.values())
    for s in sorted(names, key=lambda s: (-(quota[s] - take[s]), s))[:rest]:
        take[s] += 1
    split = ["train"] * n
    for s in names:
        for i in rng.permutation(members[s])[: take[s]]:
            split[int(i)] = "test"
    return split


def plan_procedural(seed: int, counts: Mapping[str, tuple[int, int]]) -> list[dict[str, Any]]:
    """The models a procedural build makes: category, index, model_id, split, style."""
    plan = []
    for cat in TABLETOP_CATEGORIES:
        if cat not in counts:
            continue
        train, test = counts[cat]
        n = train + test
        gen = _generator(cat)
        styles = [gen.STYLES[i % len(gen.STYLES)] for i in range(n)]
        splits = stratified_split(styles, test, np.random.default_rng([seed, category_id(cat), 7919]))
        for i in range(n):
            plan.append({"category": cat, "index": i, "model_id": f"{cat}-{i:04d}", "split": splits[i],
                         "style": styles[i]})
    return plan


def _model_rng(seed: int, category: str, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, category_id(category), index])


def _provenance(seed: int, item: dict[str, Any]) -> dict[str, Any]:
    return {"generator": "procedural", "generator_version": GENERATOR_VERSION, "seed": seed,
            "index": item["index"]}


def _is_finished(folder: Path, seed: int, item: dict[str, Any]) -> bool:
    try:
        meta = read_json(folder / "meta.json", "object model metadata")
    except (OSError, ValueError):
        return False
    return meta.get("provenance") == _provenance(seed, item) and meta.get("split") == item["split"]


def _build_one(args: tuple[str, int, dict[str, Any]]) -> str:
    root, seed, item = args
    from data.objects.build import write_model

    folder = Path(root) / item["category"] / item["model_id"]
    if _is_finished(folder, seed, item):
        return "kept"
    draft = _generator(item["category"]).generate(_model_rng(seed, item["category"], item["index"]), item["index"])
    write_model(draft, folder, model_id=item["model_id"], split=item["split"], source="procedural",
                provenance=_provenance(seed, item))
    return "built"


@contextlib.contextmanager
def build_lock(root: Path):
    """Exclusive lock on ``root/.build.lock`` (POSIX ``flock``) for the duration of a build.

    Several jobs (SLURM array tasks, DDP ranks) may call :meth:`ObjectDatabase.ensure` on
    the same folder at once: one builds, the others wait and then open the result.
    """
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".build.lock", "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def remove_leftovers(root: Path) -> None:
    """Delete temporary folders of a killed build (call under :func:`build_lock`)."""
    for pattern in ("*/.tmp-*", "*/.old-*"):
        for d in root.glob(pattern):
            shutil.rmtree(d, ignore_errors=True)


class ObjectDatabase:
    """A database of object models (see the module docstring).

    ``root`` the folder, ``id`` e.g. ``"procedural-seed0"``; models are loaded from their
    ``meta.json`` when the database is opened.
    """

    def __init__(self, root: Path, index: dict[str, Any], models: list[ObjectModel]):
        self.root = Path(root)
        self.index = index
        self.id = str(index["id"])
        self._models = sorted(models, key=lambda m: (m.category, m.model_id))
        self._by_key = {(m.category, m.model_id): m for m in self._models}

    # ----------------------------------------------------------------- opening

    @classmethod
    def open(cls, root: str | os.PathLike[str]) -> ObjectDatabase:
        """Open a complete database; errors name the missing or corrupt file."""
        root = Path(root)
        index_file = root / "index.json"
        if not index_file.is_file():
            raise FileNotFoundError(
                f"object database index {index_file} does not exist (build one with `python -m data objects --out {root}`)")
        index = read_json(index_file, "object database index")
        if not isinstance(index, dict):
            raise ValueError(f"object database index {index_file} is corrupt: expected a JSON object")
        for key in ("version", "id", "models", "counts"):
            if key not in index:
                raise ValueError(f"object database index {index_file} is missing field {key!r}")
        if index["version"] != INDEX_VERSION:
            raise ValueError(f"object database index {index_file} has version {index['version']!r}; "
                             f"this code reads version {INDEX_VERSION}")
        models = []
        for entry in index["models"]:
            try:
                folder = root / entry["path"]
            except (KeyError, TypeError):
                raise ValueError(f"object database index {index_file}: model entry {entry!r} lacks 'path'") from None
            if not (folder / "meta.json").is_file():
                raise FileNotFoundError(f"object database {root} is incomplete: {folder / 'meta.json'} is missing")
            model = ObjectModel.from_folder(folder)
            if (model.category, model.model_id) != (entry.get("category"), entry.get("model_id")):
                raise ValueError(f"object database index {index_file}: entry {entry!r} does not match {folder}/meta.json")
            models.append(model)
        return cls(root, index, models)

    @classmethod
    def build_procedural(
        cls,
        root: str | os.PathLike[str],
        *,
        seed: int = 0,
        counts: Mapping[str, tuple[int, int]] = THESIS_COUNTS,
        progress: bool = True,
        workers: int = 1,
    ) -> ObjectDatabase:
        """Generate the procedural database in ``root`` (resumable; index written last).

        ``counts`` {category: (train, test)}; ``workers`` processes (the result does not
        depend on it).
        """
        root = Path(root)
        counts = check_counts(counts)
        with build_lock(root):
            cls._build_unlocked(root, seed, counts, progress, workers)
        return cls.open(root)

    @classmethod
    def _build_unlocked(cls, root: Path, seed: int, counts: dict[str, tuple[int, int]], progress: bool,
                        workers: int) -> None:
        plan = plan_procedural(seed, counts)
        index_file = root / "index.json"
        if index_file.exists():  # rebuilding: the old index must not outlive its models
            index_file.unlink()
        remove_leftovers(root)
        jobs = [(str(root), seed, item) for item in plan]
        bar = _progress(len(jobs), progress)
        if workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                for _ in ex.map(_build_one, jobs, chunksize=4):
                    bar.update(1)
        else:
            for job in jobs:
                _build_one(job)
                bar.update(1)
        bar.close()
        planned = {(it["category"], it["model_id"]) for it in plan}
        for cat in TABLETOP_CATEGORIES:  # models of a larger earlier build with other counts
            for d in sorted((root / cat).glob("*")) if (root / cat).is_dir() else []:
                if d.is_dir() and (cat, d.name) not in planned:
                    shutil.rmtree(d)
        index = {
            "version": INDEX_VERSION,
            # The folder's name: a scene's ``object_db`` names its database by this id, found
            # under <cache>/objects/<id>; databases of one seed with other counts (the demo's
            # thesis counts x 0.1) live in other folders and so get other ids.
            "id": root.name,
            "source": "procedural",
            "seed": seed,
            "generator_version": GENERATOR_VERSION,
            "counts": {c: list(v) for c, v in counts.items()},
            "models": [{"category": it["category"], "model_id": it["model_id"], "split": it["split"],
                        "path": f"{it['category']}/{it['model_id']}"} for it in plan],
        }
        write_json_atomic(index_file, index)

    @classmethod
    def ensure(cls, root: str | os.PathLike[str], **build_kwargs: Any) -> ObjectDatabase:
        """Open ``root`` if it is complete and was built with the same seed and counts, else build it."""
        root = Path(root)
        unknown = set(build_kwargs) - {"seed", "counts", "progress", "workers"}
        if unknown:
            raise TypeError(f"ensure: unexpected build arguments {sorted(unknown)}")
        seed = int(build_kwargs.get("seed", 0))
        counts = check_counts(build_kwargs.get("counts", THESIS_COUNTS))
        db = cls._open_if_matching(root, seed, counts)
        if db is not None:
            return db
        with build_lock(root):
            db = cls._open_if_matching(root, seed, counts)  # another job may have built it meanwhile
            if db is None:
                cls._build_unlocked(root, seed, counts, bool(build_kwargs.get("progress", True)),
                                    int(build_kwargs.get("workers", 1)))
        return db if db is not None else cls.open(root)

    @classmethod
    def _open_if_matching(cls, root: Path, seed: int, counts: dict[str, tuple[int, int]]) -> ObjectDatabase | None:
        try:
            db = cls.open(root)
        except (FileNotFoundError, ValueError):
            return None
        if (db.index.get("source") == "procedural" and db.index.get("seed") == seed
                and db.index.get("generator_version") == GENERATOR_VERSION
                and {c: tuple(v) for c, v in db.index["counts"].items()} == counts):
            return db
        return None

    # ----------------------------------------------------------------- queries

    def models(self, category: str | None = None, split: str | None = None) -> list[ObjectModel]:
        """Models sorted by (category, model_id), optionally of one category and/or split."""
        if category is not None and category not in TABLETOP_CATEGORIES:
            raise ValueError(f"unknown category {category!r}; expected one of {TABLETOP_CATEGORIES}")
        if split is not None and split not in ("train", "test"):
            raise ValueError(f"unknown split {split!r}; expected 'train' or 'test'")
        return [m for m in self._models
                if (category is None or m.category == category) and (split is None or m.split == split)]

    def get(self, category: str, model_id: str) -> ObjectModel:
        """The model ``category/model_id``; ``ValueError`` naming what is missing."""
        if category not in TABLETOP_CATEGORIES:
            raise ValueError(f"unknown category {category!r}; expected one of {TABLETOP_CATEGORIES}")
        try:
            return self._by_key[(category, model_id)]
        except KeyError:
            raise ValueError(f"object database {self.root} has no {category} model {model_id!r}") from None

    def summary(self) -> dict[str, dict[str, int]]:
        """``{category: {"train": n, "test": n}}`` over the categories present."""
        out: dict[str, dict[str, int]] = {}
        for m in self._models:
            out.setdefault(m.category, {"train": 0, "test": 0})[m.split] += 1
        return {c: out[c] for c in TABLETOP_CATEGORIES if c in out}

    def __len__(self) -> int:
        return len(self._models)

    def __repr__(self) -> str:
        return f"ObjectDatabase({self.id!r}, {self.root}, {len(self)} models)"


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="object models", unit="model")
