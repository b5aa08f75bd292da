"""numpy's standard normals, compiled: the same numbers from PCG64 in less than half the time.

SimKinect draws three standard normals per pixel (the x and y pixel shifts, then the final
noise), and on one core numpy's ``Generator.standard_normal`` spends about 10 ms on the
921,600 of a 640x480 frame: more than the whole model. :func:`standard_normal` returns
exactly ``rng.standard_normal(size)``, bit for bit, and leaves ``rng`` in exactly the state
that call would, in about 4 ms. It runs numpy's two algorithms, compiled with numba:

* the PCG64 bit generator (128-bit LCG, XSL-RR output; numpy's default, ``default_rng``),
  stepped on the state read from ``rng.bit_generator.state`` and written back after;
* numpy's float64 ziggurat (256 layers, the tail and wedge rejections included), on the
  ziggurat tables numba ships for its own port of ``numpy.random``.

Only a plain ``numpy.random.PCG64`` is handled this way; any other bit generator (SFC64,
Philox, PCG64DXSM, MT19937, subclasses) goes to numpy. A self-check on first use compares
the two on a fixed seed, and if a future numpy or numba ever makes them differ, a warning
is given and numpy is used from then on: the numbers never silently change.
"""

from __future__ import annotations

import functools
import warnings

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

try:  # numba's tables of numpy's ziggurat (numba/np/random/_constants.py)
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r
except ImportError:  # pragma: no cover - a numba without them: numpy draws everything
    _TABLES = None
else:
    _TABLES = (
        np.ascontiguousarray(wi_double, np.float64),
        np.ascontiguousarray(ki_double, np.uint64),
        np.ascontiguousarray(fi_double, np.float64),
        float(ziggurat_nor_r),
        float(ziggurat_nor_inv_r),
    )

_MASK64 = (1 << 64) - 1
# PCG's default 128-bit LCG multiplier (O'Neill 2014), as numpy's pcg64.h uses it.
_MULTIPLIER = 0x2360ED051FC65DA44385DF649FCCF645
_MUL_HI = np.uint64(_MULTIPLIER >> 64)
_MUL_LO = np.uint64(_MULTIPLIER & _MASK64)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53: numpy's next_double
_JIT = dict(nopython=True, nogil=True, cache=True, error_model="numpy")


@intrinsic
def _mulhi64(typingctx, a, b):  # pragma: no cover - compiled
    """High 64 bits of the 128-bit product of two uint64 (one ``mul`` instruction)."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        wide = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(product, ir.Constant(wide, 64)), ir.IntType(64))

    return sig, codegen


@numba.jit(inline="always", **_JIT)
def _pcg64_next(hi, lo, inc_hi, inc_lo):  # pragma: no cover - compiled
    """One PCG64 step: state = state * multiplier + increment (mod 2**128), then the
    XSL-RR output of the new state. Returns (new hi, new lo, uint64 output)."""
    prod_lo = lo * _MUL_LO
    new_hi = _mulhi64(lo, _MUL_LO) + lo * _MUL_HI + hi * _MUL_LO + inc_hi
    new_lo = prod_lo + inc_lo
    if new_lo < prod_lo:  # carry out of the low word
        new_hi += np.uint64(1)
    folded = new_hi ^ new_lo
    rot = new_hi >> np.uint64(58)
    out = (folded >> rot) | (folded << ((np.uint64(64) - rot) & np.uint64(63)))
    return new_hi, new_lo, out


@numba.jit(**_JIT)
def _fill_standard_normal(state, out, wi, ki, fi, tail_r, inv_tail_r):  # pragma: no cover - compiled
    """Fill ``out`` (flat float64) with numpy's float64 ziggurat normals; ``state`` is
    uint64 [state hi, state lo, increment hi, increment lo], advanced in place."""
    hi, lo, inc_hi, inc_lo = state[0], state[1], state[2], state[3]
    for i in range(out.shape[0]):
        while True:
            hi, lo, r = _pcg64_next(hi, lo, inc_hi, inc_lo)
            idx = r & np.uint64(0xFF)
            r >>= np.uint64(8)
            rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
            x = np.float64(rabs) * wi[idx]
            if r & np.uint64(1):
                x = -x
            if rabs < ki[idx]:
                break  # the rectangle: 99 % of draws
            if idx == 0:  # the tail beyond tail_r, by Marsaglia's exponential method
                while True:
                    hi, lo, u = _pcg64_next(hi, lo, inc_hi, inc_lo)
                    xx = -inv_tail_r * np.log1p(-(np.float64(u >> np.uint64(11)) * _TO_UNIT))
                    hi, lo, u = _pcg64_next(hi, lo, inc_hi, inc_lo)
                    yy = -np.log1p(-(np.float64(u >> np.uint64(11)) * _TO_UNIT))
                    if yy + yy > xx * xx:
                        break
                x = -(tail_r + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else tail_r + xx
                break
            hi, lo, u = _pcg64_next(hi, lo, inc_hi, inc_lo)  # the wedge
            if (fi[idx - 1] - fi[idx]) * (np.float64(u >> np.uint64(11)) * _TO_UNIT) + fi[idx] < np.exp(
                -0.5 * x * x
            ):
                break
        out[i] = x
    state[0] = hi
    state[1] = lo


def _compiled_draw(bit_generator: np.random.PCG64, out: np.ndarray) -> None:
    """Fill flat float64 ``out`` from ``bit_generator`` and advance it, under its lock."""
    assert _TABLES is not None
    with bit_generator.lock:
        full = bit_generator.state
        s, inc = full["state"]["state"], full["state"]["inc"]
        state = np.array([s >> 64, s & _MASK64, inc >> 64, inc & _MASK64], np.uint64)
        _fill_standard_normal(state, out, *_TABLES)
        full["state"]["state"] = (int(state[0]) << 64) | int(state[1])
        bit_generator.state = full  # the 32-bit buffer (has_uint32, uinteger) is untouched


@functools.lru_cache(maxsize=1)
def compiled_draws_match_numpy() -> bool:
    """Whether the compiled draws equal numpy's here (checked once per process on
    200,000 draws from a fixed seed, about 0.4 % of them through the wedge or tail);
    a warning says so when they do not."""
    if _TABLES is None:
        return False
    mine, theirs = np.random.default_rng(20141201), np.random.default_rng(20141201)
    out = np.empty(200_000)
    _compiled_draw(mine.bit_generator, out)
    same = (
        np.array_equal(out, theirs.standard_normal(out.size))
        and mine.bit_generator.state == theirs.bit_generator.state
    )
    if not same:
        warnings.warn(
            f"compiled PCG64 normals differ from numpy {np.__version__}'s with numba {numba.__version__}; "
            "using numpy's (slower) draws",
            RuntimeWarning,
            stacklevel=2,
        )
    return same


def uses_compiled_draws(rng: np.random.Generator) -> bool:
    """Whether :func:`standard_normal` takes the compiled path for ``rng``."""
    return type(rng.bit_generator) is np.random.PCG64 and compiled_draws_match_numpy()


def standard_normal(rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
    """``rng.standard_normal(size)`` (float64), with the same numbers and the same state of
    ``rng`` afterwards; compiled for a PCG64 generator, numpy's own call otherwise."""
    if not uses_compiled_draws(rng):
        return rng.standard_normal(size)
    out = np.empty(size, np.float64)
    if out.size:
        _compiled_draw(rng.bit_generator, out.reshape(-1))
    return out
