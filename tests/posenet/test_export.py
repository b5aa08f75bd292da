"""Export: checkpoint -> bundle (weights_only-loadable) -> Predictor, and version refusal."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from data.sampling import prepare_inputs
from posenet.__main__ import main as posenet_main
from posenet.export import (
    IncompatibleBundleError,
    bundle_from_checkpoint,
    check_bundle,
    load_bundle,
    save_bundle,
)
from posenet.module import PoseModule
from posenet.network import FFB6DConfig
from posenet.network.synthetic import synthetic_box_batch
from posenet.predictor import Predictor
from posenet.tabletop import TabletopPrior
from posenet.version import BUNDLE_FORMAT, BUNDLE_FORMAT_VERSION, __version__
from posenet.voting import VotingConfig, vote_poses

NET = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)
SIGNS = torch.tensor([[+1, +1, +1], [+1, +1, -1], [-1, +1, +1], [-1, +1, -1],
                      [+1, -1, +1], [+1, -1, -1], [-1, -1, +1], [-1, -1, -1]], dtype=torch.float32)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A PoseModule trained two steps on synthetic frames, its heads then turned so that
    voting finds boxes (see test_predictor.voting_network), saved as a Lightning .ckpt."""
    torch.manual_seed(0)
    module = PoseModule(network=NET, voting=VotingConfig(bandwidth=0.035), lr_schedule="constant")
    data = [synthetic_box_batch(2, 48, 64, 1024, n_objects=3, seed=s) for s in range(2)]
    trainer = L.Trainer(accelerator="cpu", max_steps=2, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, DataLoader(data, batch_size=None))
    with torch.no_grad():
        for head in (module.net.heads.ctr, module.net.heads.kp):
            head.net[-1].weight.mul_(0.01)
            head.net[-1].bias.zero_()
        module.net.heads.kp.net[-1].bias.copy_((-0.04 * SIGNS).reshape(-1))
    path = tmp_path_factory.mktemp("export") / "model.ckpt"
    trainer.save_checkpoint(path)
    return path, module.eval()


def _only_plain(x) -> bool:
    if isinstance(x, torch.Tensor):
        return True
    if isinstance(x, dict):
        return all(isinstance(k, str) and _only_plain(v) for k, v in x.items())
    if isinstance(x, list):
        return all(_only_plain(v) for v in x)
    return x is None or isinstance(x, (str, int, float, bool))


def test_checkpoint_and_bundle_load_with_weights_only(checkpoint, tmp_path):
    ckpt, module = checkpoint
    raw = torch.load(ckpt, weights_only=True)  # resume and from_checkpoint rely on this
    assert raw["posenet"]["inputs"]["image_size"] == [64, 48]
    out = tmp_path / "model.pt"
    assert posenet_main(["export", "--ckpt", str(ckpt), "--out", str(out)]) == 0
    bundle = torch.load(out, weights_only=True)
    assert _only_plain(bundle)
    assert bundle["format"] == BUNDLE_FORMAT and bundle["format_version"] == BUNDLE_FORMAT_VERSION
    assert bundle["package_version"] == __version__
    assert FFB6DConfig.from_dict(bundle["network"]) == NET
    assert bundle["inputs"] == {"image_size": [64, 48], "n_points": 1024, "min_depth": 0.05, "max_depth": 3.0,
                                "foreground_fraction": 0.0, "plane_margin": 0.01}  # uniform sampling, as FFB6D
    assert VotingConfig(**bundle["voting"]) == VotingConfig(bandwidth=0.035)
    assert bundle["class_names"] == ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]
    assert bundle["metadata"]["global_step"] == 2
    expected = module.net.state_dict()
    assert set(bundle["state_dict"]) == set(expected)
    for k, v in expected.items():
        torch.testing.assert_close(bundle["state_dict"][k], v, rtol=0, atol=0)


def test_a_bundle_is_written_again_with_the_tabletop_prior_switched(checkpoint, tmp_path):
    """``export --bundle IN --tabletop on|off``: the same weights and inputs, the voting's
    prior switched, the bundle in this package's format version; plain in, plain out."""
    ckpt, _ = checkpoint
    plain, on, off = tmp_path / "plain.pt", tmp_path / "on.pt", tmp_path / "off.pt"
    assert posenet_main(["export", "--ckpt", str(ckpt), "--out", str(plain)]) == 0
    assert posenet_main(["export", "--bundle", str(plain), "--tabletop", "on", "--out", str(on)]) == 0
    assert posenet_main(["export", "--bundle", str(on), "--tabletop", "off", "--out", str(off)]) == 0
    a, b, c = (torch.load(p, weights_only=True) for p in (plain, on, off))
    assert a["voting"]["tabletop"] is None and c["voting"]["tabletop"] is None
    assert VotingConfig(**b["voting"]) == VotingConfig(bandwidth=0.035, tabletop=TabletopPrior())
    assert _only_plain(b) and b["format_version"] == BUNDLE_FORMAT_VERSION and b["inputs"] == a["inputs"]
    for k, v in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][k], v, rtol=0, atol=0)
    assert Predictor.from_checkpoint(on).voting.tabletop == TabletopPrior()
    with pytest.raises(SystemExit):  # one source only
        posenet_main(["export", "--ckpt", str(ckpt), "--bundle", str(plain), "--out", str(off)])


def test_export_sets_voting_settings_and_names_a_bad_one(checkpoint, tmp_path, capsys):
    """``export --voting FIELD=VALUE``: the voting settings replaced (weights untouched);
    an unknown field or a value that is not a number is refused, naming it, and writes nothing."""
    ckpt, _ = checkpoint
    plain, tuned = tmp_path / "plain.pt", tmp_path / "tuned.pt"
    assert posenet_main(["export", "--ckpt", str(ckpt), "--out", str(plain)]) == 0
    assert posenet_main(["export", "--bundle", str(plain), "--voting", "bandwidth=0.03", "--voting",
                         "assign_radius=0.06", "--voting", "merge_radius=none", "--out", str(tuned)]) == 0
    a, b = (torch.load(p, weights_only=True) for p in (plain, tuned))
    assert VotingConfig(**b["voting"]) == VotingConfig(bandwidth=0.03, assign_radius=0.06, merge_radius=None)
    assert b["voting"]["max_rounds"] == a["voting"]["max_rounds"] and b["format_version"] == BUNDLE_FORMAT_VERSION
    for k, v in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][k], v, rtol=0, atol=0)
    bad = tmp_path / "bad.pt"
    for item, named in (("bandwith=0.03", "bandwith"), ("bandwidth=wide", "wide"), ("bandwidth=-0.01", "bandwidth")):
        assert posenet_main(["export", "--bundle", str(plain), "--voting", item, "--out", str(bad)]) == 2
        assert named in capsys.readouterr().err and not bad.exists()


def test_predictor_reproduces_the_module_from_bundle_and_from_ckpt(checkpoint, tmp_path):
    ckpt, module = checkpoint
    b = synthetic_box_batch(1, 96, 128, 64, n_objects=3, seed=7)
    rgb = (b["rgb"][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    depth = b["xyz_map"][0, 2].numpy().astype(np.float32)
    K = b["intrinsics"][0].double().numpy()

    prep = prepare_inputs(rgb, depth, K, module.input_config, np.random.default_rng(11))
    batch = {k: torch.from_numpy(prep[k])[None] for k in ("rgb", "xyz_map", "cloud", "choose")}
    with torch.no_grad():
        ref_out = module.net(batch)
        ref = vote_poses(ref_out, batch["cloud"], module.voting)[0]
    assert ref, "the turned heads should give detections"

    out = tmp_path / "model.pt"
    save_bundle(bundle_from_checkpoint(ckpt), out)
    for source in (out, ckpt):
        pred = Predictor.from_checkpoint(source, device="cpu")
        assert pred.voting == module.voting and pred.inputs == module.input_config
        outputs, _ = pred.infer([pred.prepare(rgb, depth, K, seed=11)])
        for k in ref_out:
            torch.testing.assert_close(outputs[k], ref_out[k], rtol=0, atol=0)
        dets = pred.predict(rgb, depth, K, seed=11)
        assert [d.class_id for d in dets] == [v.class_id for v in ref]
        for d, v in zip(dets, ref, strict=True):
            np.testing.assert_array_equal(d.sRT, v.sRT)
            np.testing.assert_array_equal(d.scales, v.scales)
            assert d.score == v.score
        assert dets[0].info["model"] == str(source)


def test_incompatible_bundles_are_refused_naming_both_versions(checkpoint, tmp_path):
    ckpt, _ = checkpoint
    bundle = bundle_from_checkpoint(ckpt)
    newer = dict(bundle, format_version="2.0", package_version="3.1.0")
    path = tmp_path / "newer.pt"
    torch.save(newer, path)
    with pytest.raises(IncompatibleBundleError) as err:
        Predictor.from_checkpoint(path)
    msg = str(err.value)
    assert "2.0" in msg and "3.1.0" in msg and BUNDLE_FORMAT_VERSION in msg and __version__ in msg
    with pytest.raises(IncompatibleBundleError, match="bundle format 'someone-else/model'"):
        check_bundle(dict(bundle, format="someone-else/model"))
    # A newer minor version only adds keys: accepted.
    minor = dict(bundle, format_version=f"{BUNDLE_FORMAT_VERSION.split('.')[0]}.9", extra_key=[1, 2])
    torch.save(minor, tmp_path / "minor.pt")
    assert load_bundle(tmp_path / "minor.pt")["extra_key"] == [1, 2]
    missing = {k: v for k, v in bundle.items() if k != "state_dict"}
    with pytest.raises(ValueError, match="lacks \\['state_dict'\\]"):
        check_bundle(missing)


def test_unreadable_files_are_named(tmp_path):
    bad = tmp_path / "notes.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="notes.pt"):
        Predictor.from_checkpoint(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        Predictor.from_checkpoint(tmp_path / "missing.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="neither a posenet bundle"):
        Predictor.from_checkpoint(tmp_path / "other.pt")
    assert posenet_main(["export", "--ckpt", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "x.pt")]) == 2
    assert not (tmp_path / "x.pt").exists()
