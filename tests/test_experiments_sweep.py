"""The sweep over cells: its seeds, its intervals, and its summary of per-cell lines."""

from __future__ import annotations

import math

import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.experiments.sweep import SweepConfig, parse_seeds, summarise_cells, wilson_interval


def test_cell_seeds_are_parsed_from_ranges_and_lists():
    assert parse_seeds("1000-1003") == (1000, 1001, 1002, 1003)
    assert parse_seeds("3,5,8-9") == (3, 5, 8, 9)
    for bad in ("5-3", "a", "1,1", "-2"):
        with pytest.raises(InvalidInputError):
            parse_seeds(bad)


def test_wilson_interval_against_its_closed_form():
    # Wilson's score interval, 95 %: (p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n).
    k, n, z = 95, 100, 1.959963984540054
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(c - h, abs=1e-9) and hi == pytest.approx(c + h, abs=1e-9)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and 0.69 < lo < 0.73


def _cell(seed, successes, stitches, servo_mm, flagged=False):
    per = [
        {"index": i, "success": i < successes, "reason": None if i < successes else "collision"}
        | {"grasp_source": "vision"}
        for i in range(stitches)
    ]
    return {
        "seed": seed, "successes": successes, "stitches": stitches, "per_stitch": per, "task1_servo_mm": servo_mm,
        "task1_servo_deg": 0.2, "task1_open_loop_mm": 3.0, "task1_servo_x2_mm": 0.7,
        "registration_checks": {"B": {"ok": not flagged, "reason": "translation residual 20 mm"}},
    }  # fmt: skip


def test_the_summary_counts_stitches_over_cells_and_names_flagged_registrations():
    cells = [_cell(1, 10, 10, 0.3), _cell(2, 8, 10, 0.5, flagged=True), _cell(3, 10, 10, float("nan"))]
    s = summarise_cells(cells)
    assert s["task2"]["successes"] == 28 and s["task2"]["stitches"] == 30
    assert s["task2"]["failure_reasons"] == {"collision": 2}
    assert s["task2"]["per_cell"] == {"1": "10/10", "2": "8/10", "3": "10/10"}
    assert s["task1"]["servo_mm_mean"] == pytest.approx(0.4) and s["task1"]["servo_mm_max"] == pytest.approx(0.5)
    assert s["task1"]["cells_without_a_servo_figure"] == [3]
    assert list(s["registrations_flagged"]) == ["2"]
    assert s["start_postures_planned"] == []
    cells[0]["per_stitch"][3]["start_postures"] = {"A": "registered", "B": "planned (out of reach)"}
    assert summarise_cells(cells)["start_postures_planned"] == ["cell 1 stitch 3 robot B: planned (out of reach)"]


def test_the_summary_counts_the_stitches_whose_grasp_vision_did_not_measure():
    cells = [_cell(1, 10, 10, 0.3), _cell(2, 10, 10, 0.4)]
    why = "nominal (vision: needle grasp: only 0 needle pixels near the jaws in the left image (need 8))"
    for st in cells[1]["per_stitch"][:3]:
        st["grasp_source"] = why
    cells[1]["per_stitch"][3]["grasp_source"] = None  # refused before the needle was loaded
    t2 = summarise_cells(cells)["task2"]
    assert t2["grasps_by_vision"] == 16
    assert t2["grasp_fallbacks"] == {why: 3, "not loaded": 1}


def test_the_summary_gives_each_cells_needle_path_clearance_as_learnt_and_as_reproduced():
    cells = [_cell(1, 10, 10, 0.3), _cell(2, 10, 10, 0.4), _cell(3, 0, 1, 0.4)]
    cells[0] |= {"learnt_clearance_m": {"insert": 2e-4, "pull": 3e-4}, "reference_clearance_m": {"insert": 5.9e-4}}
    cells[1] |= {"learnt_clearance_m": {"insert": 1e-4}, "reference_clearance_m": {"insert": 5.8e-4}}
    cells[2] |= {"learnt_clearance_m": {}, "reference_clearance_m": {}}  # refused: nothing computed
    c = summarise_cells(cells)["needle_path_clearance_m"]
    assert c == {"learnt": {"1": 2e-4, "2": 1e-4}, "reproduced": {"1": 5.9e-4, "2": 5.8e-4}}


def test_each_cell_runs_the_main_job_with_its_own_seed():
    cfg = SweepConfig(seeds=(7, 9), stitches=4)
    c = cfg.for_cell(9)
    assert c.setup.seed == 9 and c.trajectory.demo_seed == 9 and c.stitches == 4 and c.constant_stitches == 0
    with pytest.raises(InvalidInputError):
        SweepConfig(seeds=(7, 7))


def test_the_recorded_command_is_what_a_user_types(monkeypatch):
    from visuoteach.experiments.provenance import provenance

    monkeypatch.setattr("sys.argv", ["/repo/src/visuoteach/__main__.py", "experiment", "sewing", "--cells", "3"])
    assert provenance()["command"] == "visuoteach experiment sewing --cells 3"
    monkeypatch.setattr("sys.argv", ["/venv/bin/visuoteach", "demo", "--quick"])
    assert provenance()["command"] == "visuoteach demo --quick"
    assert provenance("given")["command"] == "given"


def test_a_cell_line_carries_its_figures_and_the_learnt_paths_clearance(tmp_path):
    import json

    from visuoteach.experiments.sweep import _cell_line

    stitch = {"index": 0, "pair": 0, "success": False, "reason": "collision", "detail": "d", "grasp_source": "vision",
              "check": {"min_clearance_m": -1e-4}, "start_postures": {"A": "registered"}}  # fmt: skip
    summary = {
        "results": {"Task 1 servo translation error": {"value": 0.4}, "Task 1 aborted trials": {"value": 0.0}},
        "sections": {"sewing": {"per_stitch": [stitch], "cycle_time_s": 22.0, "reference_clearance_m": {"1": 2e-4}}},
    }
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    line = _cell_line(7, tmp_path)
    assert line["seed"] == 7 and line["task1_servo_mm"] == 0.4 and line["task1_aborted"] == 0.0
    assert line["successes"] == 0 and line["per_stitch"][0]["min_clearance_m"] == -1e-4
    assert line["reference_clearance_m"] == {"1": 2e-4}


def test_hold_to_design_reaches_every_cell(monkeypatch, tmp_path):
    from visuoteach.cli import main

    seen = []

    def fake_sweep(out, cfg, **kw):
        seen.append(cfg)
        cells = [_cell(s, 1, 1, 0.3) for s in cfg.seeds]
        return {"summary": summarise_cells(cells)}

    monkeypatch.setattr("visuoteach.experiments.sweep.run_sweep", fake_sweep)
    for flag, held in (([], False), (["--hold-to-design"], True)):
        assert main(["experiment", "sewing", "--cells", "2", "--stitches", "1", "-o", str(tmp_path), *flag]) == 0
        cfg = seen.pop()
        assert cfg.demo.hold_to_design is held and all(cfg.for_cell(s).hold_to_design is held for s in cfg.seeds)
