"""``visuoteach reproduce`` on the simulated cell: what it logs and prints is what happened, its exit codes,
the open-loop baseline, and one-line errors on bad input.

The task model is learnt from the simulated person's ground truth (no rendering, a few seconds); the cell
is set up small (10 Hz cameras, few calibration pairs and registration poses) to keep this file short.
Nothing here needs the stitch to succeed (today Task 2's stitches usually fail): the tests check that the
command records and reports whatever happened, truthfully.
"""

from __future__ import annotations

import io
import json
import math
import sys

import numpy as np
import pytest

from sim_demos import ground_truth_demos
from visuoteach.cli import main
from visuoteach.cli.reproduce import EXIT_FAILED, EXIT_OK, exit_code
from visuoteach.experiments.reproduction_log import TRUTH_BODIES
from visuoteach.experiments.reproduction_read import read_reproduction
from visuoteach.geometry import se3
from visuoteach.learn.task import fit_task

SMALL = ["--camera-rate", "10", "--calib-views", "6", "--register-poses", "6", "--settle-s", "0.6", "--seed", "3"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "task.json"
    fit_task(ground_truth_demos(3), k_values=range(1, 3)).save(path)
    return path


def _run(args: list[str]) -> tuple[int, str]:
    capture = pytest.MonkeyPatch()  # capsys is per test; the command prints through rich to sys.stdout
    out = io.StringIO()
    capture.setattr(sys, "stdout", out)
    try:
        code = main(args)
    finally:
        capture.undo()
    return code, out.getvalue()


@pytest.fixture(scope="module")
def servo_run(model_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("servo") / "run"
    code, text = _run(["reproduce", str(model_file), "--cell", "sim", *SMALL, "-o", str(out)])
    summary = json.loads((out / "reproduction.json").read_text())
    return code, text, read_reproduction(out / "reproduction.mcap"), summary, out


@pytest.fixture(scope="module")
def open_loop_run(model_file, tmp_path_factory):
    log = tmp_path_factory.mktemp("open") / "open.mcap"
    code, text = _run(["reproduce", str(model_file), "--cell", "sim", "--no-servo", *SMALL, "-o", str(log)])
    summary = json.loads(log.with_suffix(".json").read_text())
    return code, text, read_reproduction(log), summary


def _nan_eq(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-12)


def test_the_log_reads_back_as_the_command_reported(servo_run):
    code, text, log, summary, out = servo_run
    stitches = summary["per_stitch"]
    assert len(stitches) == 1 == len(log.stitches)
    # The exit code says whether the stitch succeeded, and the log says the same as the summary.
    assert code == (EXIT_OK if stitches[0]["success"] else EXIT_FAILED), text
    st = log.stitches[0]
    assert (st.success, st.reason, st.detail, st.failed_primitive) == (
        stitches[0]["success"], stitches[0]["reason"], stitches[0]["detail"], stitches[0]["failed_primitive"],
    )  # fmt: skip
    assert st.cycle_time_s == pytest.approx(stitches[0]["cycle_time_s"])
    prims = summary["per_primitive"]
    assert 1 <= len(prims) == len(log.primitives) <= 5
    for rec, p in zip(log.primitives, prims, strict=True):
        o = rec.outcome
        assert (rec.stitch, rec.index, o.name, o.ok, o.reason, o.detail) == (
            p["stitch"], p["index"], p["name"], p["ok"], p["reason"], p["detail"],
        )  # fmt: skip
        assert (o.t_start, o.t_end) == pytest.approx((p["t_start_s"], p["t_end_s"]))
        for r in ("A", "B"):
            assert _nan_eq(o.final_error_m[r], p["final_error_m"][r])
            assert _nan_eq(rec.true_final_error_m[r], p["true_final_error_m"][r])
    # A failed stitch stopped at its failed primitive (the ones after it were not run).
    assert all(r.outcome.ok for r in log.primitives[:-1])
    assert log.primitives[-1].outcome.ok == (st.failed_primitive is None)
    # The printout: a row per primitive and the one-line summary, with the counts of the log.
    n_ok = sum(r.outcome.ok for r in log.primitives)
    assert f"{int(st.success)} of 1 stitches succeeded with visual servoing" in text
    assert f"{len(log.primitives)} of 5 primitives run, {n_ok} ok" in text
    if not st.success:
        assert st.reason in text and f"stitch 1 (pair {st.pair}): failed" in text
    assert f"wrote {out / 'reproduction.mcap'}" in text
    frames = sum(r.outcome.duration_s for r in log.primitives) * 10.0  # the 10 Hz cameras
    shares = [f"{r} {sum(p.outcome.n_frames[r] for p in log.primitives) / frames:.0%}" for r in ("A", "B")]
    assert f"vision poses fused per camera frame: {', '.join(shares)}" in text
    assert log.metadata["servo"] is True and log.metadata["task_model"].endswith("task.json")
    assert log.metadata["command"] == "visuoteach reproduce"
    assert log.metadata["options"]["seed"] == 3 and log.metadata["options"]["no_servo"] is False


def test_the_servo_channels_agree_with_each_other_and_the_truth(servo_run):
    _, _, log, _, _ = servo_run
    windows = [(r.outcome.t_start, r.outcome.t_end) for r in log.primitives]
    T_cam_world = se3.inv(np.array(log.metadata["truth"]["T_world_cam"]))
    for r, tool in (("A", "driver_a"), ("B", "driver_b")):
        rl = log.robots[r]
        assert len(rl.measured) > 1000  # every 1 ms tick of several seconds
        np.testing.assert_array_equal(rl.measured.t, rl.estimate.t)
        np.testing.assert_array_equal(rl.measured.t, rl.reference.t)
        assert all(any(a - 1e-9 <= t <= b + 1e-9 for a, b in windows) for t in rl.measured.t[:: len(rl.measured) // 50])
        # Vision: every pose the filter fused, as many as the outcomes counted.
        assert len(rl.vision) == sum(p.outcome.n_frames[r] for p in log.primitives) > 0
        # The flange commands, through the tool's mounting, are where the robot's kinematics put the tool
        # a tick later (the joint servo follows its set-point within a tick at these speeds).
        cmd = log.commanded_tool(r)
        k = np.searchsorted(rl.measured.t, cmd.t + 1.5e-3)
        ok = k < len(rl.measured)
        lag = se3.translation_distance(cmd.T[ok], rl.measured.T[k[ok]])
        assert len(rl.command) >= len(rl.measured) - 5 and np.median(lag) < 2e-4, np.median(lag)
        # The true final error recomputed from the logged reference and truth.
        tt = log.truth[tool].t
        for rec in log.primitives:
            e = rec.true_final_error_m[r]
            if math.isnan(e):
                assert math.isnan(rec.outcome.final_error_m[r])  # a robot holding still
                continue
            # (to a tick: at a primitive boundary two ticks share a time and either may be taken; with no
            # jaw dwell between the primitives the robot is moving there)
            wants = []
            for i in np.flatnonzero(rl.reference.t <= rec.outcome.t_end)[-2:]:
                j = int(np.argmin(np.abs(tt - rl.reference.t[i])))
                wants.append(float(se3.translation_distance(rl.reference.T[i], T_cam_world @ log.truth[tool].T[j])))
            assert min(abs(e - w) for w in wants) < 2e-5, (e, wants)
            # The servo believed itself within a few mm of the reference; the truth is within a few mm too
            # (calibration, registration and tracking errors): a gross mismatch would be a frame mix-up.
            assert e < 0.01
        # Per tick: the servo's error is the estimate against the reference, the true one agrees with the
        # records' true final errors at the primitives' ends.
        t, believed, true = log.servo_errors(r)
        np.testing.assert_allclose(believed, se3.translation_distance(rl.estimate.T, rl.reference.T))
        for rec in log.primitives:
            if not math.isnan(rec.true_final_error_m[r]):
                last = true[np.flatnonzero(t <= rec.outcome.t_end)[-2:]]
                assert np.min(np.abs(last - rec.true_final_error_m[r])) < 2e-5  # to a tick, as above
    for b in TRUTH_BODIES:
        assert len(log.truth[b]) >= len(log.robots["A"].measured) - 5
    # The first primitive's jaw commands, at its start: A closed on the needle, B open.
    first = [(e.tool, e.state) for e in log.jaw_events if e.t <= windows[0][0] + 0.5]
    assert first == [("driver_a", "closed"), ("driver_b", "open")]


def test_open_loop_replays_through_the_registration_without_vision(open_loop_run):
    code, text, log, summary = open_loop_run
    st = summary["per_stitch"][0]
    assert code == (EXIT_OK if st["success"] else EXIT_FAILED), text
    assert log.metadata["servo"] is False and "stitches succeeded open loop" in text
    assert "vision poses fused" not in text
    for r in ("A", "B"):
        rl = log.robots[r]
        assert len(rl.vision) == 0 and all(p.outcome.n_frames[r] == 0 for p in log.primitives)
        # Without servoing the estimate is the registration's T_cam_base @ T_base_tool, every tick.
        T_cam_base = np.array(log.metadata["robots"][r]["T_cam_base"])
        assert len(rl.estimate) > 1000
        assert se3.translation_distance(T_cam_base @ rl.measured.T, rl.estimate.T).max() < 1e-9
    assert [(p.stitch, p.index) for p in log.primitives] == [(0, k) for k in range(len(log.primitives))]
    assert len(log.stitches) == 1 and log.stitches[0].success == st["success"]


def test_exit_code_is_zero_only_when_every_stitch_succeeded():
    class S:
        def __init__(self, success: bool):
            self.success = success

    assert exit_code([S(True), S(True)]) == EXIT_OK == 0
    assert exit_code([S(True), S(False)]) == EXIT_FAILED == 3
    assert exit_code([]) == EXIT_FAILED  # nothing reproduced is not a success


def _one_line_error(capsys, args: list[str]) -> tuple[int, str]:
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("visuoteach: error: ")
    return code, err


def test_bad_input_is_a_one_line_error(capsys, tmp_path, model_file):
    code, err = _one_line_error(capsys, ["reproduce", str(tmp_path / "missing.json"), "--cell", "sim"])
    assert code == 1 and "missing.json: not found" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code, err = _one_line_error(capsys, ["reproduce", str(bad), "--cell", "sim"])
    assert code == 1 and "not JSON" in err
    code, err = _one_line_error(capsys, ["reproduce", str(model_file), "--cell", "kuka"])
    assert code == 2 and "'kuka'" in err and "needs a robot driver" in err
    code, err = _one_line_error(capsys, ["reproduce", str(model_file)])
    assert code == 2 and "--cell" in err
    code, err = _one_line_error(capsys, ["reproduce", str(model_file), "--cell", "sim", "--stitches", "0"])
    assert code == 2 and "--stitches" in err
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"")
    code, err = _one_line_error(capsys, ["reproduce", str(model_file), "--cell", "sim", "-o", str(taken)])
    assert code == 1 and "already exists" in err


def test_a_model_of_other_tools_is_refused_before_the_cell_is_set_up(capsys, tmp_path):
    from visuoteach.demo.synthetic import sewing_demos

    path = tmp_path / "other.json"
    fit_task(sewing_demos(2, seed=0, n_per_primitive=40), k_values=range(1, 2)).save(path)
    code, err = _one_line_error(capsys, ["reproduce", str(path), "--cell", "sim", "-o", str(tmp_path / "o")])
    assert code == 1 and "has no driver_a, driver_b" in err
    assert not (tmp_path / "o").exists()
