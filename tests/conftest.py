"""Shared fixtures: a small procedural object database and a stable scene built from it.

Built once per test session under pytest's temporary folder, so tests never depend on
(or write into) the user's cache.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests run on the CPU renderer and must not spread over all cores of a CI machine; idle
# OpenMP threads must sleep rather than spin, or small torch ops slow down many times
# over when the cores are shared (measured: voting 20 ms -> 1100 ms).
os.environ.setdefault("OMP_NUM_THREADS", "2")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

SMALL_COUNTS = {"bottle": (3, 2), "bowl": (3, 2), "can": (3, 2), "mug": (3, 2)}

TESTS = Path(__file__).resolve().parent
# The slowest files (seconds of one thread, measured on the whole suite run serially), run
# first: `make test` hands whole files to its two xdist workers (--dist loadfile) in
# collection order, and a long file dealt out last leaves the other worker idle while it runs.
SLOWEST_FIRST = (
    "posenet/test_learning.py",  # 162 s
    "data/test_generate.py",  # 150 s
    "posenet/test_network_ffb6d.py",  # 90 s
    "posenet/test_ddp.py",  # 70 s
    "test_notebooks.py",  # 65 s
    "data/test_objects_shapenet.py",  # 55 s
    "posenet/test_cli.py",  # 50 s
    "data/test_datamodule.py",  # 45 s
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}

    def order(item) -> int:
        try:
            return rank.get(Path(item.path).resolve().relative_to(TESTS).as_posix(), len(rank))
        except ValueError:  # a test outside tests/
            return len(rank)

    items.sort(key=order)  # stable: within a file, and for every other file, the order stays


def shared_folder(tmp_path_factory, name: str, build) -> object:
    """``build(folder)`` for a folder shared by the pytest-xdist workers of one run, and
    what it returns. Each worker would otherwise build the same database and dataset again
    (about 40 s of CPU each); here the first worker to ask builds, under a file lock, and
    ``build`` must reuse a complete folder rather than rebuild it. Tests treat these folders
    as read-only."""
    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's folder, above every worker's own
    folder = base / f"shared-{name}"
    with FileLock(str(folder) + ".lock"):
        return build(folder)


@pytest.fixture(scope="session")
def small_db(tmp_path_factory):
    from data.objects.database import ObjectDatabase

    # ensure: opens the database when it is complete with these counts, else builds it
    return shared_folder(tmp_path_factory, "objects", lambda root: ObjectDatabase.ensure(
        root / "procedural-small", seed=0, counts=SMALL_COUNTS, progress=False))


@pytest.fixture(scope="session")
def small_scene(small_db):
    from data.scenes import SamplerConfig, SceneSampler

    sampler = SceneSampler(small_db, SamplerConfig(min_objects=5, max_objects=7))
    return sampler.sample_set("test", 0, seed=0, models="all")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, small_db):
    """A generated dataset: 2 train scenes x 4 views and 1 test scene x 2 views, 160x120,
    with SimKinect depth. Returns the dataset root (``<root>/train``, ``<root>/test``)."""
    from data.config import DatasetConfig, from_dict
    from data.generate import generate

    cfg = from_dict(DatasetConfig, {
        "seed": 5,
        "objects": {"root": str(small_db.root)},
        "sampler": {"min_objects": 5, "max_objects": 6},
        "sets": {"train": {"count": 2, "models": "train", "views": [0, 120, 600, 1000]},
                 "test": {"count": 1, "models": "test", "views": [0, 500]}},
        "render": {"width": 160, "height": 120},
    }, "tiny_dataset")

    def build(root):
        done = root.with_name(root.name + ".complete")  # beside it: the dataset holds only its own files
        if not done.exists():
            generate(cfg, root, progress=False)
            done.touch()
        return root

    return shared_folder(tmp_path_factory, "tiny_dataset", build)
