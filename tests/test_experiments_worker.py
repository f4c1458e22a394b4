"""The worker process of a run's independent stages: results, errors and progress come back; close stops
a job mid-way."""

from __future__ import annotations

import math
import threading
import time

import pytest

from visuoteach.experiments.shares import merge_results, stitch_shares
from visuoteach.experiments.worker import Worker, report


def _count(n: int) -> int:
    for k in range(n):
        report(f"step {k + 1}/{n}")
        time.sleep(0.05)
    return 10 * n


def _nap(seconds: float) -> None:
    import os

    report(f"napping {os.getpid()}")
    time.sleep(seconds)


def test_a_job_returns_its_result_and_its_progress_lines():
    w = Worker()
    try:
        lines: list[str] = []
        assert w.wait(w.submit(_count, 6), lines.append, poll_s=0.02) == 60
        assert lines and lines[-1] == "step 6/6"
        assert all(line.startswith("step ") for line in lines)
        assert w.wait(w.submit(math.hypot, 3.0, 4.0)) == 5.0  # jobs run in order on the same process
    finally:
        w.close()


def test_a_jobs_error_is_raised_in_the_parent():
    w = Worker()
    try:
        with pytest.raises(ValueError, match="math domain error"):
            w.wait(w.submit(math.sqrt, -1.0))
    finally:
        w.close()


def _crash(code: int) -> None:
    import os

    os._exit(code)


def test_a_worker_that_dies_mid_job_is_an_error_not_a_hang():
    w = Worker()
    try:
        with pytest.raises(RuntimeError, match="exit code 3"):
            w.wait(w.submit(_crash, 3))
    finally:
        w.close()


def test_close_stops_a_running_job():
    import os

    w = Worker()
    w.submit(_nap, 600.0)
    line = None
    for _ in range(1200):  # until the job has started (a minute at most)
        line = w.latest() or line
        if line:
            break
        time.sleep(0.05)
    assert line is not None and line.startswith("napping "), "the worker never started its job"
    pid = int(line.split()[1])
    w.close()  # terminated and reaped, not waited for: the nap had ten minutes to go
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    with pytest.raises(RuntimeError, match="closed"):
        w.submit(math.sqrt, 1.0)


def test_close_does_not_hang_on_a_pool_that_cannot_terminate():
    # A worker killed from outside while it held the pool's queue lock leaves Pool.terminate waiting for
    # ever; close() gives up on it after its timeout and kills the process itself.
    import os

    w = Worker()
    w.submit(_nap, 600.0)
    line = None
    for _ in range(1200):
        line = w.latest() or line
        if line:
            break
        time.sleep(0.05)
    assert line is not None, "the worker never started its job"
    pid = int(line.split()[1])
    pool = w._pool
    stuck, terminate = threading.Event(), pool.terminate
    pool.terminate = lambda: (stuck.wait(600.0), terminate())  # deadlocked until the test lets it go
    t0 = time.monotonic()
    w.close(timeout_s=1.0)
    assert time.monotonic() - t0 < 30.0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    stuck.set()  # the pool's own terminate then finishes in close()'s thread
    closer = next(t for t in threading.enumerate() if t.name == "worker-close")
    closer.join(30.0)
    assert not closer.is_alive()


@pytest.mark.parametrize(
    ("stitches", "constant", "shares"),
    [(8, 1, (3, 1)), (1, 0, (0, 0)), (2, 0, (1, 0)), (1, 1, (0, 1)), (3, 2, (0, 2)), (100, 0, (50, 0))],
)
def test_the_worker_takes_half_the_stitches_and_never_all_the_scheduled_ones(stitches, constant, shares):
    assert stitch_shares(stitches, constant) == shares
    w_sched, w_const = shares
    assert w_sched + w_const == (stitches + constant) // 2
    assert w_sched < stitches  # the first stitch stays in the calibrated session (its replay is recorded)


def test_merged_parts_are_in_stitch_order():
    from types import SimpleNamespace

    from visuoteach.experiments.stitches import SewingConfig

    a = SimpleNamespace(
        stitches=(SimpleNamespace(index=0), SimpleNamespace(index=1)), demo_duration_s=11.0,
        reference_clearance_m={"insert": 2e-4}, learnt_clearance_m={"insert": 1e-4}, design_hold="held",
    )  # fmt: skip
    b = SimpleNamespace(
        stitches=(SimpleNamespace(index=2),), demo_duration_s=11.0, reference_clearance_m={}, learnt_clearance_m={},
        design_hold="",
    )  # fmt: skip
    merged = merge_results([b, a], SewingConfig(stitches=3))
    assert [st.index for st in merged.stitches] == [0, 1, 2]
    assert merged.config.stitches == 3 and merged.demo_duration_s == 11.0
    assert merged.reference_clearance_m == {"insert": 2e-4}  # the same reference in every part; one kept
    assert merged.learnt_clearance_m == {"insert": 1e-4} and merged.design_hold == "held"
