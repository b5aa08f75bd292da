"""Input guards shared by the pose metrics: one place that turns bad arrays into clear errors.

Every public metric function validates its inputs here, so a wrong shape, a NaN or a sheared
``sRT`` fails at the call with a ``ValueError`` naming the argument and the offending index,
instead of surfacing later as a silent NaN in a table.
"""

from __future__ import annotations

import numpy as np

RIGIDITY_TOL = 1e-4
"""Largest accepted ``max |R^T R - I|`` of ``R = sR / cbrt(det sR)``.

Loose enough for poses estimated in float32 (errors near 1e-7), tight enough to reject a
shear or a non-uniform scale hidden in ``sRT`` (a 1 % shear gives 1e-2)."""

LAST_ROW_TOL = 1e-6
"""Largest accepted deviation of an ``sRT``'s last row from ``[0, 0, 0, 1]``."""


def as_float_array(x: object, name: str) -> np.ndarray:
    """``x`` as a float64 array; ``ValueError`` naming ``name`` when it cannot be one."""
    if hasattr(x, "detach"):  # torch tensors, without importing torch here
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`{name}` must be a numeric array, got {type(x).__name__}: {err}") from None
    return arr


def check_shape(arr: np.ndarray, tail: tuple[int, ...], name: str, batched: bool) -> np.ndarray:
    """Check ``arr.shape == tail`` (or ``(N, *tail)`` when ``batched``) and finiteness."""
    expected = ("N",) + tail if batched else tail
    ok = arr.ndim == len(tail) + int(batched) and arr.shape[int(batched):] == tail
    if not ok:
        raise ValueError(f"`{name}` must have shape {expected}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"`{name}` has a non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


def check_similarity(sRT: object, name: str, batched: bool) -> np.ndarray:
    """Validate 4x4 similarity transforms ``[[s R, t], [0, 1]]`` and return them as float64.

    Raises ``ValueError`` for a wrong shape, a non-finite entry, a last row other than
    ``[0, 0, 0, 1]``, ``det(sR) <= 0`` (degenerate or a reflection), or an ``sR`` that is not a
    uniformly scaled rotation (shear, non-uniform scale), naming ``name`` and the index.
    """
    arr = check_shape(as_float_array(sRT, name), (4, 4), name, batched)
    mats = arr if batched else arr[None]
    if mats.shape[0] == 0:
        return arr
    last = np.abs(mats[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    if np.any(last > LAST_ROW_TOL):
        i = int(np.argmax(last))
        raise ValueError(f"{_at(name, i, batched)} has last row {mats[i, 3].tolist()}, expected [0, 0, 0, 1]")
    sR = mats[:, :3, :3]
    det = np.linalg.det(sR)
    if np.any(det <= 0):
        i = int(np.argmin(det))
        raise ValueError(
            f"{_at(name, i, batched)} is not a proper similarity: det(sR) = {det[i]:.6g} "
            "(must be > 0; zero scale or a reflection)"
        )
    R = sR / np.cbrt(det)[:, None, None]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    if np.any(err > RIGIDITY_TOL):
        i = int(np.argmax(err))
        raise ValueError(
            f"{_at(name, i, batched)} is not a scaled rotation: max |R^T R - I| = {err[i]:.3g} "
            f"> {RIGIDITY_TOL:g} with R = sR / cbrt(det sR) (shear or non-uniform scale?)"
        )
    return arr


def check_scales(scales: object, name: str, batched: bool) -> np.ndarray:
    """Validate box extents ``(3,)`` or ``(N, 3)``: finite and non-negative."""
    arr = check_shape(as_float_array(scales, name), (3,), name, batched)
    if np.any(arr < 0):
        bad = np.argwhere(arr < 0)[0]
        raise ValueError(f"`{name}` has a negative extent {arr[tuple(bad)]:.6g} at index {tuple(int(i) for i in bad)}")
    return arr


def check_batch_lengths(**arrays: np.ndarray) -> int:
    """Common leading length of batched arrays; ``ValueError`` listing them when they differ."""
    lengths = {k: int(v.shape[0]) for k, v in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"batched arguments must have the same length, got {lengths}")
    return next(iter(lengths.values()))


def _at(name: str, i: int, batched: bool) -> str:
    return f"`{name}[{i}]`" if batched else f"`{name}`"
