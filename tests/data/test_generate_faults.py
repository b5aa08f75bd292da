"""Generation refuses bad configs and a missing explicit object database up front (nothing rendered)."""

import pytest
import yaml

from data.__main__ import main
from data.config import DatasetConfig, from_dict
from data.objects.database import ObjectDatabase


def test_a_missing_objects_root_is_refused_unless_asked_to_build(tmp_path, monkeypatch):
    import data.generate as gen

    built = []
    monkeypatch.setattr(ObjectDatabase, "ensure", classmethod(lambda cls, root, **kw: built.append(root) or root))
    cfg = from_dict(DatasetConfig, {"objects": {"root": str(tmp_path / "typo")}}, "cfg")
    with pytest.raises(FileNotFoundError, match=r"objects.root .*typo holds no object database.*--build-objects"):
        gen.open_object_db(cfg, progress=False)
    assert built == [] and not (tmp_path / "typo").exists()
    gen.open_object_db(cfg, progress=False, build=True)
    assert built == [tmp_path / "typo"]
    # The default location (objects.root unset, as in configs/data/*.yaml) is still built on first use.
    monkeypatch.setenv("TABLETOP_TWIN_CACHE", str(tmp_path / "cache"))
    gen.open_object_db(DatasetConfig(), progress=False)
    assert built[-1] == tmp_path / "cache" / "objects" / "procedural-seed0"


@pytest.mark.parametrize("raw, words", [
    ({"objects": {"root": "nowhere/objects"}}, "--build-objects"),
    ({"sets": {"train": {"count": "two"}}}, "sets.train:count: expected an integer, got 'two'"),
])
def test_the_cli_reports_errors_without_a_traceback(tmp_path, capsys, raw, words):
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    try:
        rc = main(["generate", "--config", str(cfg_path), "--out", str(tmp_path / "out"), "--no-progress"])
    except SystemExit as e:  # a bad config value stops argument parsing, as argparse does
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m data generate: error: ") and words in err and "Traceback" not in err
