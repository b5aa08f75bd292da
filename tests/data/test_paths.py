"""data.paths: the one resolver of object database folders (nothing is opened or built)."""

from pathlib import Path

import pytest

from data.config import DatasetConfig, ObjectsConfig
from data.paths import object_db_root


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TABLETOP_TWIN_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_the_default_databases(cache):
    assert object_db_root() == cache / "objects" / "procedural-seed0"
    assert object_db_root(seed=3) == cache / "objects" / "procedural-seed3"
    assert object_db_root(seed=0, counts_scale=0.1) == cache / "objects" / "procedural-seed0-x0.1"
    assert object_db_root(seed=2, counts_scale=0.25) == cache / "objects" / "procedural-seed2-x0.25"
    # a ShapeNet import has no scaled counts
    assert object_db_root(seed=1, counts_scale=0.1, shapenet=True) == cache / "objects" / "shapenet-seed1"


def test_an_explicit_folder_is_used_as_given_and_nothing_is_created(tmp_path, cache):
    assert object_db_root(tmp_path / "mine", seed=5, shapenet=True) == tmp_path / "mine"
    assert object_db_root("relative/db") == Path("relative/db")
    assert object_db_root("relative/db", db_id="procedural-seed0") == Path("relative/db")
    assert not (tmp_path / "mine").exists() and not cache.exists()


def test_a_database_id_is_a_folder_under_the_cache(cache):
    assert object_db_root(db_id="procedural-small") == cache / "objects" / "procedural-small"
    assert object_db_root(db_id="") == cache / "objects" / "procedural-seed0"  # empty: the default


def test_an_id_is_the_folder_name_of_the_default_it_names(cache):
    """A scene names its database by id (the folder name); the id of a default database
    resolves back to the same folder."""
    for kw in ({}, {"counts_scale": 0.1}, {"seed": 4, "shapenet": True}):
        root = object_db_root(**kw)
        assert object_db_root(db_id=root.name) == root


def test_generation_and_recon_find_the_same_folder(cache, tmp_path, monkeypatch):
    """recon finds the database a dataset.json's config generated from: both ask object_db_root."""
    import json

    from data.atomic import write_json_atomic
    from data.generate import open_object_db
    from data.objects.database import ObjectDatabase
    from recon.__main__ import find_database

    opened = []
    monkeypatch.setattr(ObjectDatabase, "ensure", classmethod(lambda cls, root, **kw: opened.append(Path(root))))
    monkeypatch.setattr(ObjectDatabase, "open", classmethod(lambda cls, root: opened.append(Path(root))))
    cfg = DatasetConfig(objects=ObjectsConfig(counts_scale=0.1))
    open_object_db(cfg, progress=False)
    write_json_atomic(tmp_path / "ds" / "dataset.json", {"config": json.loads(json.dumps(cfg.to_dict(), default=str))})
    (tmp_path / "ds" / "test").mkdir()
    find_database(tmp_path / "ds" / "test", None)
    assert opened == [cache / "objects" / "procedural-seed0-x0.1"] * 2
