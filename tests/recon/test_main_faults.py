"""``python -m recon`` reports a bad ``--checkpoint`` as an error, not a traceback."""

import json

import pytest

from data.objects.database import INDEX_VERSION
from recon.__main__ import main


@pytest.mark.parametrize("content", [None, b"", b"not a checkpoint"], ids=["missing", "empty", "corrupt"])
def test_a_missing_or_corrupt_checkpoint_is_an_error(tmp_path, capsys, content):
    frames = tmp_path / "scene"
    frames.mkdir()
    (frames / "0000_meta.json").write_text("{}")
    db = tmp_path / "db"
    db.mkdir()
    (db / "index.json").write_text(json.dumps({"version": INDEX_VERSION, "id": "empty", "models": [], "counts": {}}))
    ckpt = tmp_path / "model.pt"
    if content is not None:
        ckpt.write_bytes(content)
    rc = main(["--frames", str(frames), "--checkpoint", str(ckpt), "--db", str(db), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and "model.pt" in err and "Traceback" not in err
