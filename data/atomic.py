"""Atomic file writes: a temporary name in the target folder, then ``os.replace``.

A reader (or a resumed job) therefore sees either the whole file or none of it, even when
the writer is killed with SIGKILL half-way. Such a kill leaves its temporary behind
(``.{stem}.{host}~{pid}.XXXX.tmp{suffix}``); the next write of the same file, and
:func:`remove_stale_temporaries` (run when generation resumes), remove the temporaries whose
writer is gone: a process of this host that no longer runs, or any writer after
``STALE_AFTER_S`` seconds (a writer on another host of a shared file system).
"""

from __future__ import annotations

import glob
import json
import os
import re
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def write_atomic(path: str | os.PathLike[str], write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` and rename the result to ``path``; clean up on any failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path.parent, f".{glob.escape(path.stem)}.*.tmp{glob.escape(path.suffix)}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.{_writer()}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        # mkstemp creates 0600; give the file the permissions a plain open() would have.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


STALE_AFTER_S = 3600.0
_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"
_WRITER_RE = re.compile(r"\.(?P<host>[A-Za-z0-9-]+)~(?P<pid>\d+)\.[^.]*\.tmp[^/]*$")


def _writer() -> str:
    """``host~pid`` of this process, recorded in its temporaries' names."""
    return f"{_HOST}~{os.getpid()}"


def is_stale_temporary(tmp: Path, now: float | None = None) -> bool:
    """True when the temporary ``tmp``'s writer is gone: its process (on this host) no
    longer runs, or the file is older than ``STALE_AFTER_S`` (another host's writer, or a
    name without a writer)."""
    try:
        age = (time.time() if now is None else now) - tmp.stat().st_mtime
    except FileNotFoundError:
        return False
    m = _WRITER_RE.search(tmp.name)
    if m and m["host"] == _HOST and int(m["pid"]) != os.getpid():
        try:
            os.kill(int(m["pid"]), 0)
        except ProcessLookupError:
            return True
        except PermissionError:  # alive, another user's
            pass
    return age > STALE_AFTER_S


def remove_stale_temporaries(folder: str | os.PathLike[str], pattern: str = "**/.*.tmp*") -> list[Path]:
    """Delete the stale temporaries (:func:`is_stale_temporary`) matching ``pattern`` under
    ``folder`` (default: every temporary of the tree); returns what was removed."""
    removed = []
    for tmp in Path(folder).glob(pattern):
        if ".tmp" in tmp.name and tmp.is_file() and is_stale_temporary(tmp):
            try:
                tmp.unlink()
                removed.append(tmp)
            except FileNotFoundError:  # removed by another resuming process
                pass
    return removed


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""

    def _write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(data)

    return write_atomic(path, _write)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as JSON (numpy arrays become lists) to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=indent, default=json_default))


def json_default(o: Any) -> Any:
    """``json.dumps`` fallback for numpy values and paths."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
