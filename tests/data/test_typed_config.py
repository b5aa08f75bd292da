"""The one config reader and the command-line layer every stage shares (data.typed_config)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest
import yaml

from data.typed_config import (
    add_config_arguments,
    dump_yaml,
    from_dict,
    merge,
    parse_config,
    read_yaml,
    split_overrides,
)


@dataclass(frozen=True)
class Inner:
    width: int = 640
    scale: float = 1.0
    enabled: bool = True


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    views: tuple[int, ...] = (0,)
    inner: Inner = Inner()
    extra: dict = field(default_factory=dict)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stage")
    add_config_arguments(p)
    p.add_argument("--out", default=None)
    return p


def test_dotted_and_top_level_overrides_are_read_as_yaml():
    rest, over = split_overrides(["--inner.width", "320", "--out", "o", "--inner.enabled=false", "--name", "y",
                                  "--views", "[1, 2]"], fields=["name", "views", "inner"], reserved=["--out"])
    assert rest == ["--out", "o"]
    assert over == {"inner": {"width": 320, "enabled": False}, "name": "y", "views": [1, 2]}


def test_a_stage_option_of_the_same_name_wins_over_a_top_level_field():
    rest, over = split_overrides(["--name", "y"], fields=["name"], reserved=["--name"])
    assert rest == ["--name", "y"] and over == {}


def test_files_then_overrides_merge_key_by_key(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("inner: {width: 100, scale: 2.0}\nname: a\n")
    b.write_text("inner: {width: 200}\n")
    args, cfg = parse_config(_parser(), Outer, ["--config", str(a), "--config", str(b), "--inner.scale", "3"])
    assert cfg == Outer(name="a", inner=Inner(width=200, scale=3.0))
    assert args.config == [str(a), str(b)]
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"b": 3}}) == {"a": {"b": 3, "c": 2}}


def test_print_config_round_trips(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse_config(_parser(), Outer, ["--inner.width", "320", "--views", "[3, 4]", "--print_config"])
    assert exit_.value.code == 0
    printed = capsys.readouterr().out
    again = tmp_path / "printed.yaml"
    again.write_text(printed)
    _, cfg = parse_config(_parser(), Outer, ["--config", str(again)])
    assert cfg == Outer(views=(3, 4), inner=Inner(width=320))
    assert yaml.safe_load(dump_yaml(cfg)) == yaml.safe_load(printed)


@pytest.mark.parametrize("argv, culprit", [
    (["--inner.width", "640.5"], "command line:inner:width: expected an integer, got 640.5"),
    (["--inner.enabled", "maybe"], "inner:enabled: expected true or false, got 'maybe'"),
    (["--inner.widht", "3"], "unknown key(s) ['widht'] for Inner"),
    (["--inner.width"], "--inner.width needs a value"),
])
def test_a_bad_override_exits_2_naming_it(argv, culprit, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse_config(_parser(), Outer, argv)
    assert exit_.value.code == 2
    assert culprit in capsys.readouterr().err


def test_read_yaml_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="stage config not found: .*nope.yaml"):
        read_yaml(tmp_path / "nope.yaml", "stage config")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ValueError, match="bad.yaml: invalid YAML"):
        read_yaml(bad)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="list.yaml: a config must be a mapping"):
        read_yaml(listy)
    assert from_dict(Outer, read_yaml(_empty(tmp_path)), "empty") == Outer()


def _empty(tmp_path):
    p = tmp_path / "empty.yaml"
    p.write_text("")
    return p
