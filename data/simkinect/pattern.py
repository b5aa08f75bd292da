"""Synthetic Kinect-like IR dot pattern for the SimKinect disparity filter.

The original ``kinect-pattern_3x3.png`` is not available, so this module builds a
deterministic stand-in with the statistics the filter depends on:

* 495 rows x 633 columns, a 3x3 grid of 211x165 (width x height) tiles;
* isolated single-pixel dots (no two dots 8-adjacent), one in every aligned 3x3 cell,
  i.e. 34,815 dots or 11.1 % of the pixels;
* every 9x9 window (also across the periodic seam) holds 4 to 14 dots;
* the dot at each tile centre is brighter (255) than the others (:data:`DOT_VALUE`).

The pattern is periodic, so images larger than one pattern get it tiled without a seam
in these statistics. Randomness comes from an integer hash of the cell index, not from
``numpy.random``, so the pattern is the same on every numpy version and platform.
"""

from __future__ import annotations

import functools

import numpy as np

PATTERN_ROWS = 495
PATTERN_COLS = 633
TILE_ROWS = 165
TILE_COLS = 211
CELL = 3
"""Side of the aligned cells that hold exactly one dot each."""
DOT_VALUE = 160
"""Grey value of an ordinary dot."""
BRIGHT_DOT_VALUE = 255
"""Grey value of the dot at each tile centre."""
MIN_DOTS_PER_WINDOW = 4
MAX_DOTS_PER_WINDOW = 14
STATS_WINDOW = 9

_SEED = np.uint64(0x5EED_C0DE_2014_0009)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """Stateless 64-bit integer hash (SplitMix64 finaliser), element-wise on uint64."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def _window_counts(dots: np.ndarray, size: int) -> np.ndarray:
    """Number of dots in every ``size`` x ``size`` window of a periodic (torus) image.

    Entry ``[r, c]`` counts the window whose top-left corner is ``(r, c)``.
    """
    wrapped = np.pad(dots.astype(np.int32), ((0, size - 1), (0, size - 1)), mode="wrap")
    integral = np.zeros((wrapped.shape[0] + 1, wrapped.shape[1] + 1), np.int32)
    integral[1:, 1:] = wrapped.cumsum(0).cumsum(1)
    h, w = dots.shape
    return (
        integral[size : size + h, size : size + w]
        - integral[:h, size : size + w]
        - integral[size : size + h, :w]
        + integral[:h, :w]
    )


def _occupied_near(occupied: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """True where any pixel in the 3x3 neighbourhood of (rows, cols) is occupied (torus)."""
    h, w = occupied.shape
    near = np.zeros(rows.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= occupied[(rows + dy) % h, (cols + dx) % w]
    return near


@functools.cache
def native_dot_pattern() -> np.ndarray:
    """The (495, 633) uint8 pattern: 0 background, dots :data:`DOT_VALUE` / 255.

    Built once per process (about 0.1 s) and returned read-only.
    """
    h, w = PATTERN_ROWS, PATTERN_COLS
    cells_y, cells_x = h // CELL, w // CELL
    occupied = np.zeros((h, w), bool)
    value = np.zeros((h, w), np.uint8)

    # Tile-centre dots first: they are fixed and the others must keep clear of them.
    centre_rows = np.repeat(np.arange(3) * TILE_ROWS + TILE_ROWS // 2, 3)
    centre_cols = np.tile(np.arange(3) * TILE_COLS + TILE_COLS // 2, 3)
    occupied[centre_rows, centre_cols] = True
    value[centre_rows, centre_cols] = BRIGHT_DOT_VALUE
    has_dot = np.zeros((cells_y, cells_x), bool)
    has_dot[centre_rows // CELL, centre_cols // CELL] = True

    # Each cell ranks its 9 positions by a hash; it takes the best one that is not
    # 8-adjacent to a dot already placed. Cells of one class are never neighbours, also
    # across the periodic seam, so a class can be placed at once: the class is the parity
    # of the cell index, with the last cell row / column (odd counts) a class of its own.
    # The cell centre is always free (its neighbours lie inside the cell), so every cell
    # gets exactly one dot.
    cy, cx = np.meshgrid(np.arange(cells_y), np.arange(cells_x), indexing="ij")
    class_y = np.where(cy == cells_y - 1, 2, cy % 2)
    class_x = np.where(cx == cells_x - 1, 2, cx % 2)
    cell_id = (cy * cells_x + cx).astype(np.uint64)
    keys = _splitmix64(_SEED ^ (cell_id[..., None] * np.uint64(16) + np.arange(9, dtype=np.uint64)))
    ranking = np.argsort(keys, axis=-1, kind="stable")  # (cells_y, cells_x, 9)
    for py in (0, 1, 2):
        for px in (0, 1, 2):
            in_class = (class_y == py) & (class_x == px) & ~has_dot
            for rank in range(9):
                sel_y, sel_x = np.nonzero(in_class)
                if sel_y.size == 0:
                    break
                pos = ranking[sel_y, sel_x, rank]
                rows = sel_y * CELL + pos // CELL
                cols = sel_x * CELL + pos % CELL
                free = ~_occupied_near(occupied, rows, cols)
                occupied[rows[free], cols[free]] = True
                value[rows[free], cols[free]] = DOT_VALUE
                in_class[sel_y[free], sel_x[free]] = False
    if not occupied.reshape(cells_y, CELL, cells_x, CELL).any(axis=(1, 3)).all():
        raise AssertionError("dot pattern: a cell was left without a dot")

    # One dot per aligned cell guarantees >= 4 dots per 9x9 window (2x2 cells are always
    # fully inside). Crowded windows are thinned by moving the offending dots of partly
    # covered cells to their cell centre, which no other cell's dot can touch.
    for _ in range(50):
        counts = _window_counts(occupied, STATS_WINDOW)
        crowded_r, crowded_c = np.nonzero(counts > MAX_DOTS_PER_WINDOW)
        if crowded_r.size == 0:
            break
        for r, c in zip(crowded_r, crowded_c, strict=True):
            _thin_window(occupied, value, int(r), int(c))
    else:
        raise AssertionError("dot pattern: could not bring every window to <= 14 dots")
    value.setflags(write=False)
    return value


def _thin_window(occupied: np.ndarray, value: np.ndarray, r: int, c: int) -> None:
    """Move one dot of the window at top-left (r, c) to its cell centre, outside the window."""
    h, w = occupied.shape
    for dy in range(STATS_WINDOW):
        for dx in range(STATS_WINDOW):
            y, x = (r + dy) % h, (c + dx) % w
            if not occupied[y, x] or value[y, x] == BRIGHT_DOT_VALUE:
                continue
            cy, cx = (y // CELL) * CELL + 1, (x // CELL) * CELL + 1
            inside_y = (cy - r) % h < STATS_WINDOW
            inside_x = (cx - c) % w < STATS_WINDOW
            if inside_y and inside_x:
                continue
            occupied[y, x], value[y, x] = False, 0
            occupied[cy, cx], value[cy, cx] = True, DOT_VALUE
            return


@functools.lru_cache(maxsize=8)
def dot_pattern(height: int, width: int) -> np.ndarray:
    """(height, width) uint8 dot pattern: the native one from the top-left corner, tiled.

    Read-only; cached for the last few sizes.
    """
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise ValueError(f"dot_pattern: height and width must be positive integers, got {height}x{width}")
    native = native_dot_pattern()
    reps = (-(-int(height) // PATTERN_ROWS), -(-int(width) // PATTERN_COLS))
    tiled = np.tile(native, reps)[:height, :width].copy()
    tiled.setflags(write=False)
    return tiled
