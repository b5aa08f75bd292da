"""The notebooks in notebooks/, executed end to end so that they cannot rot.

They read a ``make demo`` folder (``dataset/{train,test}/`` and ``model.pt``, found through
``TWIN_DEMO_DIR``). Here that folder is built from the session's ``tiny_dataset`` and a tiny
FFB6D-8OBB trained for a few steps with the posenet CLI (``configs/posenet/tiny.yaml``, as the
demo trains) and exported as a bundle. Notebook 2 runs that network as it is: its detections
are nonsense, which the evaluation and the failure analysis must survive. Notebook 3 runs from
the oracle detections (``TWIN_DEMO_DETECTOR=oracle``): a few-step network fills the table with
dozens of overlapping boxes whose physical refinement alone takes minutes, while the oracle
gives a close twin and takes the grasp through the transfer to the original scene. (The
reconstruction's predictor plumbing has its own test in tests/recon/test_reconstruct.py.)

Each notebook runs in a fresh kernel of this interpreter's environment (a kernelspec written
for ``sys.executable``, checked from inside the kernel); a failing cell fails the test with the
cell's source and traceback. The executed notebooks are kept in the test's tmp folder.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
NAMES = ("01_dataset_tour", "02_train_evaluate", "03_recon_grasp")
CELL_TIMEOUT_S = 300
KERNEL_NAME = "tabletop-twin-notebook-tests"
TRAIN_STEPS = 3
MIN_FIGURES = {"01_dataset_tour": 6, "02_train_evaluate": 2, "03_recon_grasp": 2}
"""Figures each notebook draws (notebook 2's failure-case crops need a detection that overlaps
an object, so they are not counted)."""

pytestmark = pytest.mark.filterwarnings("ignore:LightningCLI's args parameter is intended")


def read(name: str) -> nbformat.NotebookNode:
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


def test_every_notebook_is_tested_and_committed_without_outputs():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)
    for name in NAMES:
        nb = read(name)
        nbformat.validate(nb)
        code = [c for c in nb.cells if c.cell_type == "code"]
        dirty = [i for i, c in enumerate(nb.cells)
                 if c.cell_type == "code" and (c.outputs or c.execution_count is not None)]
        assert not dirty, f"{name}.ipynb: cells {dirty} hold outputs; clear them before committing"
        assert "TWIN_DEMO_DIR" in code[0].source and "make demo" in code[0].source, name
        assert 8 <= len(nb.cells) <= 16, f"{name}.ipynb has {len(nb.cells)} cells"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory, tiny_dataset) -> Path:
    """A folder laid out like ``outputs/demo``: ``dataset`` (the tiny dataset) and ``model.pt``."""
    import torch

    from posenet.cli import PoseCLI
    from posenet.export import bundle_from_checkpoint, save_bundle

    root = tmp_path_factory.mktemp("demo")
    (root / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
    work = root / "posenet"
    args = [
        "fit", "--config", str(REPO / "configs" / "posenet" / "tiny.yaml"),
        f"--data.train_root={tiny_dataset / 'train'}",
        f"--data.val_root={tiny_dataset / 'test'}",
        f"--data.test_root={tiny_dataset / 'test'}",
        "--data.num_workers=0", "--data.batch_size=2", "--data.eval_batch_size=2",
        f"--trainer.max_steps={TRAIN_STEPS}", "--trainer.max_time=null", "--trainer.limit_val_batches=0",
        "--trainer.logger=false", "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
        "--model.cycle_step_size=2",
        f"--trainer.default_root_dir={work}",
        f"--checkpoint.dirpath={work / 'checkpoints'}",
        f"--results.output_dir={work / 'predictions'}",
    ]
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        cli = PoseCLI(args=args)
    finally:
        torch.set_num_threads(threads)
    assert cli.trainer.global_step == TRAIN_STEPS
    save_bundle(bundle_from_checkpoint(work / "checkpoints" / "last.ckpt"), root / "model.pt")
    return root


@pytest.fixture(scope="module")
def kernel_specs(tmp_path_factory):
    """A kernelspec manager that knows only a kernel of this interpreter (``sys.executable``),
    whatever kernels the user's Jupyter folders hold."""
    from ipykernel.kernelspec import install
    from jupyter_client.kernelspec import KernelSpecManager

    prefix = tmp_path_factory.mktemp("jupyter")
    install(prefix=str(prefix), kernel_name=KERNEL_NAME, display_name="tabletop-twin notebook tests")
    kernels = prefix / "share" / "jupyter" / "kernels"
    assert json.loads((kernels / KERNEL_NAME / "kernel.json").read_text())["argv"][0] == sys.executable
    return KernelSpecManager(kernel_dirs=[str(kernels)])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "env"),
    [
        ("01_dataset_tour", {}),
        ("02_train_evaluate", {}),
        ("03_recon_grasp", {"TWIN_DEMO_DETECTOR": "oracle"}),
    ],
    ids=["dataset_tour", "train_evaluate", "recon_grasp-oracle"],
)
def test_notebook_runs(name, env, demo_dir, kernel_specs, tmp_path, monkeypatch):
    from jupyter_client.manager import KernelManager
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    monkeypatch.setenv("TWIN_DEMO_DIR", str(demo_dir))
    # The notebooks work from the repository root; the robot assets must not land in its cache.
    monkeypatch.setenv("TABLETOP_TWIN_CACHE", str(tmp_path / "cache"))
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    nb = read(name)
    nb.cells.append(nbformat.v4.new_code_cell("import sys\nprint(sys.prefix, end='')"))
    km = KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=kernel_specs)
    # The kernel starts in notebooks/, as Jupyter starts it for a notebook there.
    client = NotebookClient(nb, km=km, timeout=CELL_TIMEOUT_S, resources={"metadata": {"path": str(NOTEBOOKS)}})
    try:
        client.execute()
    except CellExecutionError as err:
        pytest.fail(f"{name}.ipynb ({env or 'defaults'}): a cell failed\n{err}", pytrace=False)
    finally:
        nbformat.write(nb, tmp_path / f"{name}.ipynb")

    kernel_prefix = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
    assert kernel_prefix == sys.prefix, "the kernel did not run in this interpreter's environment"
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert figures >= MIN_FIGURES[name], f"{name}.ipynb drew {figures} figures"
    text = "".join(o.get("text", "") + o.get("data", {}).get("text/markdown", "") for o in outputs)
    if name == "02_train_evaluate":
        assert "| exact |" in text and "| nocs |" in text  # the mAP table with both IoU definitions
    if name == "03_recon_grasp":
        from data.scene_spec import SceneSpec

        scene = sorted((demo_dir / "dataset" / "test").glob("*/scene.json"))[0]
        n = len(SceneSpec.load(scene).objects)
        # Ground-truth detections: one twin object per object, and a grasp that holds in the
        # twin, so that its joint commands are replayed in the original scene.
        assert f"{n} detections -> {n} twin objects" in text and "scene Chamfer" in text, text
        assert "in the original:" in text and "(stage replay)" in text, text
