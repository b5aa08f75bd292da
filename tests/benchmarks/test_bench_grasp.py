"""The full-benchmark section of ``benchmarks.bench_grasp``: what it says about exploration."""

from __future__ import annotations

from benchmarks.bench_grasp import exploration_lines


def _outcome(success: bool, steps: int, stop: str, optimise_s: float = 0.0, wall_s: float = 5.0) -> dict:
    active = {"steps": steps, "steps_refused": int(steps == 3), "stop": stop, "optimise_s": optimise_s}
    return {"success": success, "wall_s": wall_s, "extra": {"active": active}}


def test_exploration_lines_count_the_attempts_that_moved_and_why_each_stopped():
    outcomes = [_outcome(True, 0, "grasp"), _outcome(True, 0, "grasp"), _outcome(False, 5, "no occluded region", 8.0, 30.0),
                _outcome(True, 3, "grasp", 4.0, 20.0), _outcome(False, 0, "no occluded region")]
    blank, text = exploration_lines(outcomes)
    assert blank == ""
    assert text.startswith("Exploration: 2 of 5 attempts moved the arm (8 steps, 1 refused as colliding; 1 of them")
    assert "6.0 s of optimisation and 25.0 s in all" in text
    assert text.endswith("grasp 3 (3), no occluded region 2 (0).")
    # other methods record no exploration: no line
    assert exploration_lines([{"success": True, "wall_s": 1.0, "extra": {}}]) == []
