"""bench_failures and posenet.diagnostics.diagnose_frame on ray-cast tabletop frames.

The frames are built here: upright boxes on a table seen by a camera looking at the table
centre, ray-cast exactly (depth, instance mask, 9-DoF labels, camera pose). An "oracle"
network answers from the labels (class, centre and corner offsets of the box a point is
in), so that through a real :class:`posenet.Predictor` every object must be matched with
exact figures, and relabelling one object's points shows up as its reason.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

from benchmarks.bench_failures import diagnose_dataset, main, pick, section, summary
from data.conventions import NOCS_CORNER_SIGNS, look_at_opencv, nine_dof_from_metric, split_sRT, upright_pose
from data.datasets import FrameDataset
from data.nocs_format import Frame, InstanceLabel, write_frame
from data.sampling import InputConfig
from posenet.diagnostics import MATCHED, STATUSES, diagnose_frame
from posenet.predictor import Predictor
from posenet.voting import VotingConfig

W, H = 160, 120
K = np.array([[150.0, 0.0, W / 2 - 0.5], [0.0, 150.0, H / 2 - 0.5], [0.0, 0.0, 1.0]])
# (instance id, class, (x, y) on the table, canonical extents (x, height, z), handle visible)
OBJECTS = [(1, 6, (-0.12, 0.0), (0.10, 0.09, 0.07), True),
           (2, 2, (0.10, 0.08), (0.12, 0.06, 0.12), True),
           (3, 4, (0.08, -0.10), (0.07, 0.12, 0.07), True)]


@pytest.fixture(autouse=True)
def _two_threads():
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)


def table_frame(elevation_deg: float = 90.0, objects=OBJECTS, distance: float = 0.9) -> Frame:
    """A ray-cast frame of world-axis-aligned upright boxes on the table z = 0."""
    el = math.radians(elevation_deg)
    eye = np.array([distance * math.cos(el), 0.0, distance * math.sin(el)])
    T = look_at_opencv(eye, [0.0, 0.0, 0.0])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1).reshape(-1, 3)
    d = rays @ T[:3, :3].T  # world directions; a point at parameter s has camera depth s
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(d[:, 2] < 0, -eye[2] / d[:, 2], np.inf)
        mask = np.zeros(len(rays), dtype=np.int32)
        for iid, _, (x, y), (ex, h, ez), _ in objects:
            lo, hi = np.array([x - ex / 2, y - ez / 2, 0.0]), np.array([x + ex / 2, y + ez / 2, h])
            t1, t2 = (lo - eye) / d, (hi - eye) / d
            near = np.nanmax(np.minimum(t1, t2), axis=1)
            far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (near <= far) & (near > 0) & (near < depth)
            depth = np.where(hit, near, depth)
            mask = np.where(hit, iid, mask)
    depth = np.where(np.isfinite(depth), depth, 0.0).reshape(H, W).astype(np.float32)
    mask = mask.reshape(H, W)
    T_cv_world = np.linalg.inv(T)
    instances = []
    for iid, cls, (x, y), ext, hv in objects:
        sRT, scales = nine_dof_from_metric(T_cv_world @ upright_pose(x, y, ext[1] / 2, 0.0), np.asarray(ext))
        instances.append(InstanceLabel(iid, cls, f"m{iid}", sRT, scales, handle_visible=hv,
                                       visible_pixels=int((mask == iid).sum())))
    rgb = np.full((H, W, 3), 120, dtype=np.uint8)
    rgb[mask > 0] = (40 * mask[mask > 0, None]).astype(np.uint8)
    return Frame(rgb=rgb, depth=depth, mask=mask, intrinsics=K, instances=instances, camera_pose=T,
                 depth_noisy=depth.copy(), frame_id="0000")


class OracleNet(torch.nn.Module):
    """Answers from the labels: each point inside a GT box (3 mm margin) gets its class
    (or ``relabel[instance id]``) and the exact centre and corner offsets."""

    def __init__(self, instances, relabel=None):
        super().__init__()
        self.instances, self.relabel = instances, dict(relabel or {})

    def forward(self, batch):
        xyz = batch["cloud"][..., :3].double()
        B, N = xyz.shape[:2]
        labels = torch.zeros(B, N, dtype=torch.long)
        ctr, kp = torch.zeros(B, N, 3, dtype=torch.float64), torch.zeros(B, N, 8, 3, dtype=torch.float64)
        for g in self.instances:
            R, t, s = (torch.as_tensor(a) for a in split_sRT(g.sRT))
            ext = s * torch.as_tensor(g.scales)
            inside = (((xyz - t) @ R).abs() <= ext / 2 + 0.003).all(-1)
            corners = t + (torch.as_tensor(NOCS_CORNER_SIGNS) * ext / 2) @ R.T
            labels[inside] = self.relabel.get(g.instance_id, g.class_id)
            ctr[inside] = xyz[inside] - t
            kp[inside] = xyz[inside][:, None, :] - corners
        logits = torch.nn.functional.one_hot(labels, 7).permute(0, 2, 1).float() * 8.0
        return {"seg_logits": logits, "ctr_offsets": ctr.float(), "kp_offsets": kp.float()}


def oracle_predictor(frame, relabel=None):
    return Predictor(OracleNet(frame.instances, relabel), InputConfig(image_size=(W, H), n_points=1024), VotingConfig())


def test_an_oracle_network_through_the_predictor_matches_every_object_exactly():
    frame = table_frame(50.0)
    pred = oracle_predictor(frame)
    records = diagnose_frame(pred, frame, name="scene/0000")
    assert [r.instance_id for r in records] == [1, 2, 3]
    choose = pred.prepare(frame.rgb, frame.depth_noisy, K)["choose"]
    dets = pred.predict(frame.rgb, frame.depth_noisy, K, dense=False)
    assert len(dets) == 3
    for r in records:
        assert r.status == MATCHED and r.frame == "scene/0000"
        assert r.n_points == int((frame.mask.ravel()[choose] == r.instance_id).sum()) >= 10
        assert dets[r.detection].class_id == r.class_id
        assert r.iou_exact > 0.97 and r.tilt_deg < 1.0 and r.trans_cm < 0.3
        assert r.elevation_deg == pytest.approx(50.0)
        assert r.width_ratio == pytest.approx(1.0, abs=0.02)
    mug, bowl = records[0], records[1]
    assert not mug.symmetric and abs(mug.yaw_deg) < 1.0 and mug.extent_ratio == pytest.approx(1.0, abs=0.02)
    assert bowl.symmetric and np.isnan(bowl.yaw_deg) and np.isnan(bowl.extent_ratio[[0, 2]]).all()


def test_relabelled_points_and_a_hidden_object_show_up_as_their_reasons():
    """The mug's points predicted as background, the can's as bowls, and a fourth object
    that only 4 sampled points fall on (a sliver at the image's edge)."""
    sliver = (4, 1, (0.0, 0.33), (0.3, 0.02, 0.004), True)
    frame = table_frame(90.0, OBJECTS + [sliver])
    pred = oracle_predictor(frame, relabel={1: 0, 3: 2, 4: 0})
    recs = {r.instance_id: r for r in diagnose_frame(pred, frame)}
    assert recs[1].status == "wrong_class" and recs[1].predicted_as == 0
    assert recs[2].status == MATCHED
    assert recs[3].status == "wrong_class" and recs[3].predicted_as == 2
    assert recs[4].n_points < 10 and recs[4].status == "few_points"
    assert all(r.elevation_deg == pytest.approx(90.0) for r in recs.values())


def test_the_summary_and_section_of_an_oracle_run():
    frames = [table_frame(90.0), table_frame(50.0), table_frame(30.0)]

    pred = oracle_predictor(frames[0])

    class Listing:  # what diagnose_dataset needs of a FrameDataset
        refs = [type("Ref", (), {"name": f"s/{i:04d}"})() for i in range(3)]

        def __getitem__(self, i):
            pred.network.instances = frames[i].instances  # the oracle answers for the frame it is given
            return frames[i]

    records = diagnose_dataset(pred, Listing(), [0, 1, 2])
    meta = {"machine": "test", "bundle": "oracle", "frames_root": "mem", "frames": 3, "views": None, "limit": None,
            "depth": "noisy", "seconds": 1.0, "min_points": 10, "json": "x.json"}
    js = summary(records, meta)
    assert js["all"]["objects"] == 9 and js["all"]["matched_fraction"] == 1.0
    assert js["all"]["median_iou_exact"] > 0.97 and js["all"]["median_trans_cm"] < 0.3
    assert list(js["per_class"]) == ["bowl", "can", "mug"]
    assert js["per_class"]["mug"]["handle_yaw_within_20_of_all"] == 1.0
    assert js["per_class"]["mug"]["median_extent_ratio"]["width_xz"] == pytest.approx(1.0, abs=0.02)
    assert {k: v["frames"] for k, v in js["per_elevation"].items()} == {"90 (top-down)": 1, "40-60": 1, "20-40": 1}
    text = section(js)
    assert text.startswith("## Failure anatomy") and "Machine: test." in text
    assert "| all | 9 | 9 (100%) | 0 | 0 | 0 | 0 | 0 | 0 | 0 |" in text
    assert "| mug, handle visible | 3 | 3 (100%) |" in text
    # Every Markdown table has as many cells in each row as in its header.
    cells = [len(re.findall(r"(?<!\\)\|", line)) if line.startswith("|") else 0 for line in text.splitlines()]
    for prev, cur in zip(cells, cells[1:], strict=False):
        assert not (prev and cur) or prev == cur
    assert max(cells) == 13  # the figure tables: 12 columns


def test_pick_spreads_frames_evenly():
    assert pick(5, None) == [0, 1, 2, 3, 4]
    assert pick(330, 3) == [0, 164, 329]
    assert pick(4, 10) == [0, 1, 2, 3]


@pytest.mark.slow
def test_the_script_accounts_for_every_object_with_a_random_bundle(tmp_path):
    """End to end from disk: frames in the NOCS layout, a random tiny bundle, the section,
    the JSON and one record per ground-truth object."""
    from posenet.export import make_bundle, save_bundle
    from posenet.module import class_names
    from posenet.network import FFB6D, FFB6DConfig

    root = tmp_path / "test"
    for k, el in enumerate((90.0, 50.0)):
        write_frame(root / "test_00000", f"{k * 120:04d}", table_frame(el))
    cfg = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)
    torch.manual_seed(0)
    bundle = make_bundle(cfg, FFB6D(cfg).state_dict(), InputConfig(image_size=(64, 48), n_points=1024),
                         VotingConfig(), class_names(cfg.num_classes))
    save_bundle(bundle, tmp_path / "model.pt")
    out, js_path, rec_path = tmp_path / "failures.md", tmp_path / "failures.json", tmp_path / "objects.jsonl"
    rc = main(["--bundle", str(tmp_path / "model.pt"), "--frames", str(root), "--threads", "2", "--out", str(out),
               "--json", str(js_path), "--records", str(rec_path)])
    assert rc == 0
    js = json.loads(js_path.read_text())
    n_gt = sum(len(FrameDataset(root)[i].instances) for i in range(2))
    assert js["frames"] == 2 and js["all"]["objects"] == n_gt == 6
    assert sum(js["all"]["counts"].values()) == n_gt and set(js["all"]["counts"]) == set(STATUSES)
    assert sum(s["objects"] for s in js["per_class"].values()) == n_gt
    assert set(js["per_elevation"]) == {"90 (top-down)", "40-60"}
    lines = [json.loads(x) for x in rec_path.read_text().splitlines()]
    assert len(lines) == n_gt and all(x["status"] in STATUSES for x in lines)
    assert {x["frame"] for x in lines} == {"test_00000/0000", "test_00000/0120"}
    text = out.read_text()
    assert text.startswith("## Failure anatomy") and "Machine: " in text and "(2 frames, all views" in text
    # --views keeps the top-down frame only.
    assert main(["--bundle", str(tmp_path / "model.pt"), "--frames", str(root), "--views", "0", "--out", str(out),
                 "--json", str(js_path)]) == 0
    assert json.loads(js_path.read_text())["frames"] == 1
    assert main(["--bundle", str(tmp_path / "missing.pt"), "--frames", str(root)]) == 2
