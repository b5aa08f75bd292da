"""The compiled PCG64 normals are numpy's own: same numbers, same generator state after."""

from __future__ import annotations

import numpy as np
import pytest

from data.simkinect import normals
from data.simkinect.normals import compiled_draws_match_numpy, standard_normal, uses_compiled_draws


def _pair(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    return np.random.default_rng(seed), np.random.default_rng(seed)


@pytest.mark.parametrize("size", [0, 1, 7, 1000, (3, 5, 2), (480, 640, 3)])
def test_same_numbers_and_state_as_numpy(size):
    for seed in range(5):
        mine, theirs = _pair(seed)
        got, want = standard_normal(mine, size), theirs.standard_normal(size)
        assert got.dtype == want.dtype == np.float64 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
        assert mine.bit_generator.state == theirs.bit_generator.state
        assert mine.random() == theirs.random()  # the stream goes on identically


def test_wedge_and_tail_draws_are_numpy_s():
    """A million draws take both rejection branches: the tail (|x| beyond the ziggurat's
    last layer, about 260 draws) and the wedges (a further uniform, about 1 %)."""
    mine, theirs = _pair(12345)
    got = standard_normal(mine, 1_000_000)
    np.testing.assert_array_equal(got, theirs.standard_normal(1_000_000))
    assert np.count_nonzero(np.abs(got) > normals._TABLES[3]) > 100


def test_successive_calls_equal_one_long_call():
    mine, theirs = _pair(7)
    parts = [standard_normal(mine, (4, 6, 2)), standard_normal(mine, (4, 6))]
    np.testing.assert_array_equal(np.concatenate([q.ravel() for q in parts]), theirs.standard_normal(72))


def test_buffered_32_bit_draw_survives():
    """PCG64 keeps half a 64-bit output for the next 32-bit draw; the normals leave it."""
    mine, theirs = _pair(3)
    for rng in (mine, theirs):
        rng.integers(0, 1000, size=3, dtype=np.uint32)
    assert mine.bit_generator.state["has_uint32"] == 1
    np.testing.assert_array_equal(standard_normal(mine, 100), theirs.standard_normal(100))
    np.testing.assert_array_equal(
        mine.integers(0, 1000, size=5, dtype=np.uint32), theirs.integers(0, 1000, size=5, dtype=np.uint32)
    )


@pytest.mark.parametrize(
    "bit_generator", [np.random.SFC64, np.random.PCG64DXSM, np.random.Philox, np.random.MT19937]
)
def test_other_bit_generators_use_numpy(bit_generator):
    mine, theirs = np.random.Generator(bit_generator(5)), np.random.Generator(bit_generator(5))
    assert not uses_compiled_draws(mine)
    np.testing.assert_array_equal(standard_normal(mine, 50), theirs.standard_normal(50))
    np.testing.assert_array_equal(mine.random(4), theirs.random(4))  # states are dicts of arrays here


def test_default_rng_takes_the_compiled_path():
    assert uses_compiled_draws(np.random.default_rng(0))


def test_a_mismatch_warns_and_falls_back_to_numpy(monkeypatch):
    """If numba's tables ever stop matching numpy's ziggurat, the self-check catches it:
    one warning, and numpy's numbers from then on."""
    wi, ki, fi, r, inv_r = normals._TABLES
    broken_wi = wi.copy()
    broken_wi[1:] = np.nextafter(broken_wi[1:], np.inf)  # one ulp off
    monkeypatch.setattr(normals, "_TABLES", (broken_wi, ki, fi, r, inv_r))
    compiled_draws_match_numpy.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="differ from numpy"):
            assert not uses_compiled_draws(np.random.default_rng(0))
        mine, theirs = _pair(11)
        np.testing.assert_array_equal(standard_normal(mine, 1000), theirs.standard_normal(1000))
    finally:
        compiled_draws_match_numpy.cache_clear()
