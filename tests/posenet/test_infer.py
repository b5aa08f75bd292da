"""``python -m posenet infer`` and shipped-model names (posenet.shipped)."""

import json

import pytest
import torch

from data.sampling import InputConfig
from posenet import shipped
from posenet.__main__ import main as posenet_main
from posenet.export import make_bundle
from posenet.network import FFB6D, FFB6DConfig
from posenet.voting import VotingConfig


def random_bundle(path, foreground_fraction=0.7):
    net = FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024)
    torch.manual_seed(0)
    bundle = make_bundle(net, FFB6D(net).state_dict(), InputConfig((80, 60), 1024, foreground_fraction=foreground_fraction),
                         VotingConfig(), ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"],
                         {"epoch": 0, "global_step": 0})
    torch.save(bundle, path)
    return path


def test_a_shipped_name_resolves_under_models(tmp_path, monkeypatch):
    monkeypatch.setattr(shipped, "MODELS_DIR", tmp_path)
    random_bundle(tmp_path / "my_net.pt")
    assert shipped.resolve_model("my_net") == tmp_path / "my_net.pt"
    assert shipped.resolve_model("my_net.pt") == tmp_path / "my_net.pt"
    assert shipped.shipped_models() == ["my_net"]
    other = random_bundle(tmp_path / "elsewhere.pt")
    assert shipped.resolve_model(str(other)) == other  # a path wins
    with pytest.raises(FileNotFoundError, match=r"no_such_net.*shipped: elsewhere, my_net"):
        shipped.resolve_model("no_such_net")
    from posenet import Predictor

    pred = Predictor.from_checkpoint("my_net")
    assert pred.inputs.foreground_fraction == 0.7  # the bundle's sampling comes with it


@pytest.mark.render
def test_infer_writes_results_that_evaluate_reads_and_resumes(tiny_dataset, tmp_path):
    bundle = random_bundle(tmp_path / "model.pt")
    out = tmp_path / "pred"
    assert posenet_main(["infer", "--model", str(bundle), "--frames", str(tiny_dataset / "test"),
                         "--out", str(out), "--threads", "1"]) == 0
    files = sorted(out.glob("*.json"))
    assert len(files) == 2  # the test scene's two views
    frame = json.loads(files[0].read_text())
    assert frame["image_id"].startswith("test_") and len(frame["gt_class_ids"]) >= 5
    stamp = files[0].stat().st_mtime_ns
    assert posenet_main(["infer", "--model", str(bundle), "--frames", str(tiny_dataset / "test"),
                         "--out", str(out), "--views", "top-down"]) == 0
    assert files[0].stat().st_mtime_ns == stamp  # resumed: nothing rewritten
    assert posenet_main(["evaluate", str(out), "--iou", "exact", "--out", str(tmp_path / "eval")]) == 0
    assert posenet_main(["infer", "--model", "no_such_net", "--frames", str(tiny_dataset / "test"),
                         "--out", str(out)]) == 2
