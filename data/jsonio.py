"""Reading a JSON file with an error that names the file, what it should hold and where it broke.

The writers are in :mod:`data.atomic` (``write_json_atomic``); every reader of the project's
JSON files (sidecars, scene specs, model metadata, database indexes, ``dataset.json``,
pose results) goes through :func:`read_json`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def read_json(path: str | os.PathLike[str], what: str) -> Any:
    """The parsed content of the JSON file ``path``, which should hold ``what`` (e.g. ``"scene spec"``).

    Raises ``FileNotFoundError`` ("<what> not found: <path>") for a missing file and
    ``ValueError`` ("<path>: not valid JSON (<what>): <reason> at line L, column C") for a
    syntax error, or for a file that is not UTF-8 text. Other ``OSError``\\ s (a folder, no
    permission) pass through; they name the path themselves.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({what}): not UTF-8 text (byte {err.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({what}): {err.msg} at line {err.lineno}, column {err.colno}") from None
