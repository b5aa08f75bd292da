"""SimKinect: dot pattern statistics, fast == reference bit for bit, torch == numpy on the
same draws, input handling, and the model's quantised levels on fronto-parallel planes."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
import torch

from data.simkinect import (
    KinectNoiseParams,
    add_kinect_noise,
    add_kinect_noise_reference,
    add_kinect_noise_torch,
    dot_pattern,
)
from data.simkinect.fast import noise_from_draws, noise_from_draws_numpy
from data.simkinect.params import checked_depth
from data.simkinect.pattern import (
    BRIGHT_DOT_VALUE,
    DOT_VALUE,
    PATTERN_COLS,
    PATTERN_ROWS,
    TILE_COLS,
    TILE_ROWS,
    native_dot_pattern,
)
from data.simkinect.reference import filter_disparity_reference, reference_from_draws
from data.simkinect.torch_noise import kinect_noise_from_draws_torch

FB = 480.0 * 0.075


# --------------------------------------------------------------------------- scenes


def _plane(h: int, w: int, z0: float, gx: float = 0.0, gy: float = 0.0) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (z0 + gx * xx + gy * yy).astype(np.float32)


def _scene(kind: str, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A float32 depth image (m) of one of several kinds, randomised by ``rng``."""
    yy, xx = np.mgrid[:h, :w]
    if kind == "plane":
        return _plane(h, w, rng.uniform(0.4, 3.0), rng.uniform(-4e-3, 4e-3), rng.uniform(-4e-3, 4e-3))
    if kind == "steps":
        d = _plane(h, w, rng.uniform(0.5, 1.5))
        for _ in range(3):
            c = rng.integers(0, w)
            d[:, c:] += np.float32(rng.uniform(-0.3, 0.3))
        return np.clip(d, 0.2, None)
    if kind == "sphere":
        d = _plane(h, w, rng.uniform(1.0, 2.0), 1e-3, 0.0)
        cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(5, max(h, w) / 2)
        inside = (yy - cy) ** 2 + (xx - cx) ** 2 < r**2
        bulge = np.sqrt(np.maximum(r**2 - (yy - cy) ** 2 - (xx - cx) ** 2, 0)) * 2e-3
        d[inside] -= bulge[inside].astype(np.float32)
        return d
    if kind == "holes":
        d = _plane(h, w, rng.uniform(0.5, 2.0), 2e-3, -1e-3)
        d[rng.random((h, w)) < 0.1] = 0
        y0, x0 = rng.integers(0, h), rng.integers(0, w)
        d[y0 : y0 + h // 4, x0 : x0 + w // 3] = 0
        return d
    if kind == "border":  # invalid frame around a valid object, plus content touching edges
        d = np.zeros((h, w), np.float32)
        d[2:-2, 3:-1] = _plane(h, w, 0.8, 1e-3, 1e-3)[2:-2, 3:-1]
        d[:, :2] = 1.2
        return d
    if kind == "noise":  # rough surface: many windows fail test 2
        return (1.0 + rng.normal(0, 0.02, (h, w))).astype(np.float32)
    if kind == "mixed":
        d = _plane(h, w, 1.0, 3e-3, 0.0)
        d[rng.random((h, w)) < 0.3] *= np.float32(rng.uniform(0.5, 1.5))
        return d
    raise ValueError(kind)


KINDS = ["plane", "steps", "sphere", "holes", "border", "noise", "mixed"]
SIZES = [(40, 50), (47, 61), (63, 82), (81, 99), (120, 160)]


def _assert_identical(depth: np.ndarray, seed: int, **params) -> np.ndarray:
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    fast = add_kinect_noise(depth, rng_a, **params)
    ref = add_kinect_noise_reference(depth, rng_b, **params)
    assert fast.dtype == np.float32 and fast.shape == depth.shape
    mismatch = np.flatnonzero(fast.view(np.uint32) != ref.view(np.uint32))
    assert mismatch.size == 0, (
        f"{mismatch.size} pixels differ, first at {np.unravel_index(mismatch[0], depth.shape)}"
    )
    # Both consumed exactly the same draws.
    assert rng_a.random() == rng_b.random()
    return fast


# --------------------------------------------------------------------------- dot pattern


def test_native_pattern_statistics():
    p = native_dot_pattern()
    assert p.shape == (PATTERN_ROWS, PATTERN_COLS) == (495, 633) and p.dtype == np.uint8
    assert PATTERN_ROWS == 3 * TILE_ROWS and PATTERN_COLS == 3 * TILE_COLS
    dots = p > 0
    assert set(np.unique(p)) == {0, DOT_VALUE, BRIGHT_DOT_VALUE}
    assert 34_000 <= dots.sum() <= 35_500
    assert abs(dots.mean() - 0.11) < 0.005

    # Isolated single-pixel dots: no two dots 8-adjacent, across the periodic seam too.
    neighbours = sum(
        np.roll(np.roll(dots, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)
    )
    assert not (dots & (neighbours > 0)).any()

    # Every 9x9 window (with wrap-around, i.e. also in a tiled image) holds 4..14 dots.
    wrapped = np.pad(dots.astype(np.int64), ((0, 8), (0, 8)), mode="wrap")
    windows = np.lib.stride_tricks.sliding_window_view(wrapped, (9, 9))[:PATTERN_ROWS, :PATTERN_COLS]
    counts = windows.sum(axis=(2, 3))
    assert counts.min() >= 4 and counts.max() <= 14
    assert 8.5 < counts.mean() < 9.5

    # A brighter dot at the centre of each of the 3x3 tiles, and only there.
    bright = np.argwhere(p == BRIGHT_DOT_VALUE)
    expected = sorted(
        (ty * TILE_ROWS + TILE_ROWS // 2, tx * TILE_COLS + TILE_COLS // 2)
        for ty in range(3)
        for tx in range(3)
    )
    assert sorted(map(tuple, bright)) == expected
    assert BRIGHT_DOT_VALUE > DOT_VALUE


def test_pattern_deterministic_cropped_and_tiled():
    native = native_dot_pattern()
    # Pinned: a change of the generator would silently change every noisy dataset.
    assert int(native.astype(np.int64).sum()) == 34_806 * DOT_VALUE + 9 * BRIGHT_DOT_VALUE
    assert np.array_equal(dot_pattern(480, 640)[:, :633], native[:480])
    assert np.array_equal(dot_pattern(100, 70), native[:100, :70])
    big = dot_pattern(1100, 1400)
    assert big.shape == (1100, 1400)
    assert np.array_equal(big[495:990, 633:1266], native)
    assert np.array_equal(big[990:, 1266:], native[:110, :134])
    with pytest.raises(ValueError, match="height and width"):
        dot_pattern(0, 10)


# --------------------------------------------------------------------------- fast == reference


@pytest.mark.parametrize("kind", KINDS)
def test_fast_matches_reference_bit_for_bit(kind):
    rng = np.random.default_rng(100 + KINDS.index(kind))
    for i, (h, w) in enumerate(SIZES):
        _assert_identical(_scene(kind, h, w, rng), seed=1000 + i)


@pytest.mark.parametrize("shape", [(1, 1), (3, 4), (9, 9), (10, 10), (11, 13), (17, 9), (25, 26)])
def test_tiny_sizes(shape):
    rng = np.random.default_rng(7)
    out = _assert_identical(_scene("plane", *shape, rng), seed=3)
    if min(shape) < 10:  # no window fits the original's loop bound
        assert not out.any()


@pytest.mark.parametrize(
    "params",
    [
        {"focal_baseline": 600.0 * 0.075},
        {"window": 7, "fill_radius_sq": 4},
        {"disparity_steps": 4},
        {"disparity_steps": 16, "inlier_distance": 0.05},
        {"shift_std": 0.0, "noise_std": 0.0},
        {"shift_std": 1.3, "dot_ratio": 1.05},
        {"noise_depth_scale": 200.0},
    ],
)
def test_fast_matches_reference_with_other_params(params):
    rng = np.random.default_rng(11)
    for kind in ("steps", "holes", "sphere"):
        _assert_identical(_scene(kind, 64, 90, rng), seed=5, **params)


def test_extreme_depths_match_and_stay_finite():
    d = _plane(48, 64, 1.0)
    d[5:20, 5:20] = 1e-6  # disparity 3.6e7: huge but valid
    d[20:35, 30:50] = 5e3  # disparity rounds to 0: depth inf -> invalid
    d[35:, :] = 1e8
    out = _assert_identical(d, seed=9)
    assert np.isfinite(out).all() and (out >= 0).all()
    assert not out[22:33, 33:47].any()


@pytest.mark.slow
def test_fast_matches_reference_full_frame():
    rng = np.random.default_rng(2024)
    d = _scene("sphere", 480, 640, rng)
    d[_scene("holes", 480, 640, rng) == 0] = 0
    _assert_identical(d, seed=42)


def test_vectorised_numpy_path_matches_compiled_path():
    p = KinectNoiseParams()
    rng = np.random.default_rng(77)
    for kind, (h, w) in zip(KINDS, SIZES + SIZES[:2], strict=True):
        depth = checked_depth(_scene(kind, h, w, rng))
        shifts = rng.normal(0, 0.5, (h, w, 2)).astype(np.float32)
        noise = rng.normal(size=(h, w))
        compiled = noise_from_draws(depth, shifts, noise, p)
        assert np.array_equal(noise_from_draws_numpy(depth, shifts, noise, p), compiled), kind


def test_float16_and_float64_inputs_are_accepted():
    d = _scene("sphere", 50, 60, np.random.default_rng(1))
    out16 = _assert_identical(d.astype(np.float16), seed=2)
    out64 = _assert_identical(d.astype(np.float64), seed=2)
    assert out16.dtype == out64.dtype == np.float32
    assert np.array_equal(out64, add_kinect_noise(d, np.random.default_rng(2)))  # float32 input exact in f64


def test_pre_drawn_noise_of_wrong_shape_is_rejected():
    with pytest.raises(ValueError, match="do not fit a 20x30 image"):
        noise_from_draws(np.ones((20, 30)), np.zeros((20, 31, 2)), np.zeros((20, 30)), KinectNoiseParams())


# --------------------------------------------------------------------------- the reference itself


def _disc_reach(centres: np.ndarray, radius_sq: int) -> np.ndarray:
    reach = np.zeros_like(centres)
    r = int(math.isqrt(radius_sq))
    h, w = centres.shape
    for cy, cx in np.argwhere(centres):
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                if dy * dy + dx * dx <= radius_sq and 0 <= cy + dy < h and 0 <= cx + dx < w:
                    reach[cy + dy, cx + dx] = True
    return reach


def _nearest_accepted_fill(
    disp: np.ndarray, accepted: np.ndarray, radius_sq: int, invalid: float
) -> np.ndarray:
    """Closed form of the fill: nearest accepted dot, ties to the first in raster order."""
    out = np.full(disp.shape, invalid)
    h, w = disp.shape
    dots = np.argwhere(accepted)  # raster order
    for y in range(h):
        for x in range(w):
            d2 = (dots[:, 0] - y) ** 2 + (dots[:, 1] - x) ** 2
            if d2.size and d2.min() <= radius_sq:
                out[y, x] = disp[tuple(dots[np.argmin(d2)])]  # argmin: first of the ties
    return out


def test_reference_filter_on_constant_disparity_accepts_every_dot():
    p = KinectNoiseParams()
    h, w = 40, 52
    disp = np.full((h, w), 36.0)
    pattern = dot_pattern(h, w)
    out = filter_disparity_reference(disp, pattern, p)
    centres = np.zeros((h, w), bool)
    centres[4 : h - 5, 4 : w - 5] = pattern[4 : h - 5, 4 : w - 5] > 0  # the loop bound
    reach = _disc_reach(centres, 9)
    assert np.all(out[reach] == 36.0)
    assert np.all(out[~reach] == p.invalid_disparity)
    assert not reach[0].any() and not reach[-2:].any() and not reach[:, 0].any() and not reach[:, -2:].any()


def _accepted_oracle(disp: np.ndarray, pattern: np.ndarray, p: KinectNoiseParams) -> np.ndarray:
    """Which dot centres pass both window tests (written from the model description)."""
    h, w = disp.shape
    yy, xx = np.mgrid[-4:5, -4:5]
    r2 = (yy**2 + xx**2).astype(np.float64)
    weight = np.where(r2 == 0, 1.0, 1.0 / np.where(r2 == 0, 1.0, r2 * 1.2**2))
    out = np.zeros((h, w), bool)
    for y in range(4, h - 5):
        for x in range(4, w - 5):
            if not pattern[y, x]:
                continue
            win = disp[y - 4 : y + 5, x - 4 : x + 5]
            mass = pattern[y - 4 : y + 5, x - 4 : x + 5].astype(np.int64)
            valid = win < p.invalid_disparity
            limit = mass.sum() / 255.0 / 1.2
            if not mass[valid].sum() / 255.0 > limit or not valid[4, 4]:
                continue
            inlier = valid & (np.abs(win - win[valid].mean()) * weight < 0.1)
            out[y, x] = mass[inlier].sum() / 255.0 > limit
    return out


def test_reference_fill_is_nearest_accepted_dot_with_raster_ties():
    p = KinectNoiseParams()
    rng = np.random.default_rng(5)
    h, w = 36, 44
    disp = np.round(rng.uniform(20, 60, (h, w)) * 8) / 8
    disp[rng.random((h, w)) < 0.05] = p.invalid_disparity
    # Smooth patches with distinct values so that both tests pass in places and fail in others.
    for i, (y, x) in enumerate([(2, 2), (16, 22), (18, 3), (3, 24)]):
        bumps = np.where(rng.random((18, 20)) < 0.08, 0.25, 0.0)
        disp[y : y + 18, x : x + 20] = 30.0 + i + bumps
    pattern = dot_pattern(h, w)
    accepted = _accepted_oracle(disp, pattern, p)
    assert 20 < accepted.sum() < (pattern[4:-5, 4:-5] > 0).sum()
    out = filter_disparity_reference(disp, pattern, p)
    expected = _nearest_accepted_fill(disp, accepted, 9, p.invalid_disparity)
    assert np.array_equal(out, expected)


def test_invalid_centre_with_passing_dots_is_skipped_not_asserted():
    p = KinectNoiseParams()
    h, w = 30, 30
    pattern = dot_pattern(h, w)
    disp = np.full((h, w), 36.0)
    cy, cx = [(y, x) for y, x in np.argwhere(pattern > 0) if 10 <= y <= 18 and 10 <= x <= 18][0]
    disp[cy, cx] = p.invalid_disparity
    window = pattern[cy - 4 : cy + 5, cx - 4 : cx + 5].astype(np.int64)
    assert (window.sum() - pattern[cy, cx]) / 255.0 > window.sum() / 255.0 / 1.2  # test 1 passes
    out = filter_disparity_reference(disp, pattern, p)
    # The centre is not accepted but a neighbouring dot fills it with the plane's value.
    assert out[cy, cx] == 36.0
    d = np.full((h, w), 1.0, np.float32)
    d[cy, cx] = 0.0
    _assert_identical(d, seed=1, shift_std=0.0)


# --------------------------------------------------------------------------- input handling


@pytest.mark.parametrize("fn", [add_kinect_noise, add_kinect_noise_reference])
def test_bad_input_raises_clear_value_error(fn):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"2-D.*\(4, 5, 1\)"):
        fn(np.ones((4, 5, 1), np.float32), rng)
    with pytest.raises(ValueError, match=r"2-D.*\(7,\)"):
        fn(np.ones(7, np.float32), rng)
    with pytest.raises(ValueError, match="uint16"):
        fn(np.ones((20, 20), np.uint16), rng)
    with pytest.raises(ValueError, match="int64"):
        fn(np.ones((20, 20), np.int64), rng)
    with pytest.raises(ValueError, match="0x5"):
        fn(np.ones((0, 5), np.float32), rng)
    with pytest.raises(ValueError, match="unknown SimKinect parameter"):
        fn(np.ones((20, 20), np.float32), rng, focal=1.0)
    with pytest.raises(TypeError, match="RandomState"):
        fn(np.ones((20, 20), np.float32), np.random.RandomState(0))


def test_params_validation():
    assert KinectNoiseParams().focal_baseline == 36.0
    with pytest.raises(ValueError, match="focal_baseline"):
        KinectNoiseParams(focal_baseline=-1.0)
    with pytest.raises(ValueError, match="focal_baseline"):
        KinectNoiseParams(focal_baseline=float("nan"))
    with pytest.raises(ValueError, match="window"):
        KinectNoiseParams(window=8)
    with pytest.raises(ValueError, match="disparity_steps"):
        KinectNoiseParams(disparity_steps=10)
    with pytest.raises(ValueError, match="fill_radius_sq"):
        KinectNoiseParams(window=5, fill_radius_sq=9)
    with pytest.raises(ValueError, match="shift_std"):
        KinectNoiseParams(shift_std=-0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        KinectNoiseParams().window = 7  # type: ignore[misc]


@pytest.mark.parametrize("fn", [add_kinect_noise, add_kinect_noise_reference])
def test_nan_inf_negative_depth_are_invalid(fn):
    rng = np.random.default_rng(4)
    clean = _scene("sphere", 60, 80, rng)
    bad = clean.copy()
    zeroed = clean.copy()
    regions = [
        (slice(5, 25), slice(5, 25), np.nan),
        (slice(30, 50), slice(10, 30), np.inf),
        (slice(10, 40), slice(40, 60), -0.5),
        (slice(45, 55), slice(60, 75), -np.inf),
    ]
    for ys, xs, value in regions:
        bad[ys, xs] = value
        zeroed[ys, xs] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from deep inside either
        out = fn(bad, np.random.default_rng(8))
    assert np.isfinite(out).all()
    assert np.array_equal(out, fn(zeroed, np.random.default_rng(8)))
    for ys, xs, _ in regions:  # interiors of the invalid regions stay invalid
        inner = out[ys, xs][4:-4, 4:-4]
        assert not inner.any()


def test_checked_depth_does_not_modify_input():
    d = np.array([[np.nan, -1.0], [np.inf, 2.0]], np.float32)
    c = checked_depth(d)
    assert c.dtype == np.float64 and np.array_equal(c, [[0, 0], [0, 2.0]])
    assert np.isnan(d[0, 0])


# --------------------------------------------------------------------------- statistics on planes


def _predicted_levels(z: float, p: KinectNoiseParams) -> tuple[np.ndarray, np.ndarray]:
    """Output levels (m) on a fronto-parallel plane at ``z`` and their probabilities."""
    d8 = np.rint(p.focal_baseline * p.disparity_steps / (z + p.depth_epsilon))
    frac = p.focal_baseline * p.disparity_steps / z % 1
    assert abs(frac - 0.5) > 1e-6, "choose a depth away from a disparity rounding boundary"
    zq = p.focal_baseline / (d8 / p.disparity_steps)
    a = p.noise_numerator / np.round(zq * p.noise_depth_scale)
    m = np.arange(np.floor(a) - 4, np.floor(a) + 6)
    cdf = lambda x: 0.5 * (1 + np.vectorize(math.erf)(x / math.sqrt(2)))  # noqa: E731
    # round(a + n/6 + 0.5) = m  <=>  m - 0.5 <= a + 0.5 + n/6 < m + 0.5
    prob = cdf((m - a) / p.noise_std) - cdf((m - 1 - a) / p.noise_std)
    levels = (p.noise_numerator / m) / p.noise_depth_scale
    return levels.astype(np.float32), prob


def test_plane_takes_the_predicted_quantised_levels():
    p = KinectNoiseParams()
    for i, z in enumerate([0.53, 0.87, 1.31, 2.07, 3.3]):
        out = add_kinect_noise(np.full((90, 120), z, np.float32), np.random.default_rng(i))
        interior = out[6:-6, 6:-6]
        valid = interior[interior > 0]
        assert valid.size > 0.99 * interior.size  # a plane is almost fully accepted
        levels, prob = _predicted_levels(z, p)
        assert np.isin(valid, levels).all(), f"z={z}: values off the predicted levels"
        freq = np.array([(valid == lv).mean() for lv in levels])
        assert np.abs(freq - prob).max() < 0.02, f"z={z}: level frequencies {freq} vs {prob}"


def test_noise_spread_grows_with_distance_like_disparity_quantisation():
    p = KinectNoiseParams()
    rng = np.random.default_rng(99)
    measured, predicted = [], []
    for z in [0.5, 1.0, 2.0, 4.0]:
        errors, expected_sq = [], []
        # Several planes within a few quantisation steps average out the rounding phase.
        for zj in z * (1 + 0.013 * np.arange(8) + 0.0011):
            out = add_kinect_noise(np.full((60, 80), zj, np.float32), rng)[6:-6, 6:-6]
            errors.append(out[out > 0] - np.float32(zj))
            levels, prob = _predicted_levels(float(zj), p)
            expected_sq.append(float((prob * (levels - zj) ** 2).sum()))
        measured.append(float(np.sqrt(np.mean(np.concatenate(errors) ** 2))))
        predicted.append(math.sqrt(np.mean(expected_sq)))
    measured, predicted = np.array(measured), np.array(predicted)
    assert np.all(np.abs(measured / predicted - 1) < 0.1), (measured, predicted)
    assert np.all(np.diff(measured) > 0)
    # Disparity quantisation makes the depth step grow like z^2 (~ z^2 / 351.3 m), so
    # beyond the 1 cm rounding floor of short range the spread grows faster than z.
    assert measured[3] / measured[1] > 4.0


def test_noise_free_plane_known_answer():
    p = KinectNoiseParams(shift_std=0.0, noise_std=0.0)
    z = 1.234
    out = add_kinect_noise(np.full((40, 40), z, np.float32), np.random.default_rng(0), p)
    d8 = np.rint(36.0 * 8 / (np.float64(np.float32(z)) + 1e-10))
    a = 35130 / np.round(36.0 / (d8 / 8) * 100)
    expected = np.float32(35130 / np.round(a + 0.5) / 100)
    pattern = dot_pattern(40, 40)
    centres = np.zeros((40, 40), bool)
    centres[4:35, 4:35] = pattern[4:35, 4:35] > 0
    reach = _disc_reach(centres, 9)
    assert np.all(out[reach] == expected)
    assert not out[~reach].any()


# --------------------------------------------------------------------------- torch


@pytest.mark.parametrize(
    "p",
    [
        KinectNoiseParams(),
        KinectNoiseParams(window=7, fill_radius_sq=5, disparity_steps=16, focal_baseline=45.0),
    ],
)
def test_torch_matches_numpy_on_the_same_draws(p):
    rng = np.random.default_rng(31)
    h, w = 72, 96
    depths = np.stack([_scene(k, h, w, rng) for k in ("sphere", "holes", "steps", "border")])
    depths[1, 3:9, 3:9] = np.nan
    clean = np.stack([checked_depth(d) for d in depths])
    shifts = (rng.normal(0, 0.5, (4, h, w, 2))).astype(np.float32)
    noise = rng.normal(size=(4, h, w))
    expected = np.stack([noise_from_draws(clean[i], shifts[i], noise[i], p) for i in range(4)])
    got = kinect_noise_from_draws_torch(
        torch.from_numpy(clean), torch.from_numpy(shifts), torch.from_numpy(noise), p
    ).numpy()
    assert got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), expected.view(np.uint32))  # exact, not within a level
    # and the reference agrees on those draws too
    assert np.array_equal(reference_from_draws(clean[0], shifts[0], noise[0], p), expected[0])


def test_torch_public_api():
    depth = torch.from_numpy(np.stack([_plane(50, 60, 1.0), _plane(50, 60, 2.0)]))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    a = add_kinect_noise_torch(depth, g1)
    b = add_kinect_noise_torch(depth, g2)
    assert a.shape == (2, 50, 60) and a.dtype == torch.float32 and a.device == depth.device
    assert torch.equal(a, b)
    assert torch.equal(a, add_kinect_noise_torch(depth.double(), torch.Generator().manual_seed(3)))
    p = KinectNoiseParams()
    for i, z in enumerate([1.0, 2.0]):
        levels, _ = _predicted_levels(z + 1e-9, p)
        inner = a[i, 6:-6, 6:-6].numpy()
        assert np.isin(inner[inner > 0], levels).all() and (inner > 0).mean() > 0.99
    bad = depth.clone()
    bad[0, 10:30, 10:30] = float("nan")
    bad[1, 10:30, 10:30] = -1.0
    out = add_kinect_noise_torch(bad, torch.Generator().manual_seed(3))
    assert torch.isfinite(out).all() and not out[:, 14:26, 14:26].any()
    with pytest.raises(ValueError, match=r"\(B, H, W\).*\(50, 60\)"):
        add_kinect_noise_torch(depth[0])
    with pytest.raises(ValueError, match="dtype"):
        add_kinect_noise_torch(depth.to(torch.int32))
    with pytest.raises(ValueError, match="torch.Tensor"):
        add_kinect_noise_torch(depth.numpy())
