"""Every stage's command line takes ``--config``, an override of any field by its key and
``--print_config`` (data.typed_config), and every config file of ``configs/`` round-trips
through its stage: what ``--print_config`` prints, read back with ``--config``, prints the
same config again."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _data(argv: list[str]) -> None:
    from data.__main__ import main

    main(["generate", *argv])


def _recon(argv: list[str]) -> None:
    from recon.__main__ import main

    main(argv)


def _grasp(argv: list[str]) -> None:
    from grasp.__main__ import main

    main(["benchmark", "--method", "oracle", *argv])


def _demo(argv: list[str]) -> None:
    from scripts.demo import main

    main(argv)


# stage -> (its command line, its config files)
STAGES: dict[str, tuple[Callable[[list[str]], None], list[Path]]] = {
    "data": (_data, sorted((ROOT / "configs" / "data").glob("*.yaml"))),
    "recon": (_recon, sorted((ROOT / "configs" / "recon").glob("*.yaml"))),
    "grasp": (_grasp, sorted((ROOT / "configs" / "grasp").glob("*.yaml"))),
    "demo": (_demo, [ROOT / "configs" / "demo.yaml"]),
}
CASES = [(stage, path) for stage, (_, paths) in STAGES.items() for path in paths]
# One leaf per stage that an override must reach (key, value as typed, value as YAML reads it back).
OVERRIDE = {"data": ("render.width", "320", 320), "recon": ("cover.enabled", "false", False),
            "grasp": ("execution.max_candidates", "7", 7), "demo": ("train_minutes", "2.5", 2.5)}


def printed(stage: str, argv: list[str]) -> str:
    """What ``--print_config`` prints for the stage's command line ``argv`` (it exits 0)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        STAGES[stage][0]([*argv, "--print_config"])
    assert exit_.value.code == 0, out.getvalue()
    return out.getvalue()


def test_every_config_directory_has_files():
    assert all(paths for _, paths in STAGES.values()), {s: len(p) for s, (_, p) in STAGES.items()}


@pytest.mark.parametrize("stage, path", CASES, ids=[f"{s}:{p.name}" for s, p in CASES])
def test_each_config_file_round_trips_through_its_stage(stage, path, tmp_path):
    first = printed(stage, ["--config", str(path)])
    again = tmp_path / "printed.yaml"
    again.write_text(first)
    assert printed(stage, ["--config", str(again)]) == first
    # The file's own values are in what was printed (it holds only what differs from the defaults).
    flat_file, flat_printed = _flatten(yaml.safe_load(path.read_text()) or {}), _flatten(yaml.safe_load(first))
    for key, value in flat_file.items():
        assert key in flat_printed, key
        if not isinstance(value, list):
            assert flat_printed[key] == value, key


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_an_override_reaches_its_field(stage):
    key, text, value = OVERRIDE[stage]
    base = _flatten(yaml.safe_load(printed(stage, [])))
    changed = _flatten(yaml.safe_load(printed(stage, [f"--{key}", text])))
    assert changed[key] == value
    assert {k: v for k, v in changed.items() if k != key} == {k: v for k, v in base.items() if k != key}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_an_unknown_key_exits_2_naming_it(stage, capsys):
    key = OVERRIDE[stage][0] + "_typo"
    with pytest.raises(SystemExit) as exit_:
        STAGES[stage][0]([f"--{key}", "1", "--print_config"])
    assert exit_.value.code == 2
    assert key.split(".")[-1] in capsys.readouterr().err


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
