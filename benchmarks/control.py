"""Control benchmarks: one 1 kHz control tick (filter predict, update when a 30 Hz frame arrives, PBVS, command).

Run: ``PYTHONPATH=src python benchmarks/control.py``. Prints the tick's median and p99 (all ticks, and the
ticks that fuse a frame), against two baselines run in the same process on the same data: filterpy's
``KalmanFilter`` doing the same predict/update on a 6-vector (no pose math, no servo), and the same tick
written with ``scipy.spatial.transform.Rotation`` (through ``geometry.se3``) instead of the closed forms.
Goal: median <= 50 us, so the loop holds KUKA FRI's 1 kHz with room to spare.
"""

from __future__ import annotations

import time

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from visuoteach.control import PAPER_Q, PAPER_R, PBVS, DualRateKalman, reference_twists
from visuoteach.geometry import se3

N_TICKS = 20000
FRAME_EVERY = 33  # 1 kHz robot, 30 Hz camera
LATENCY_TICKS = 100


class _NullDriver:
    """A driver that only stores the set-point (the command's cost is the driver's, not ours)."""

    def __init__(self) -> None:
        self.setpoint = np.eye(4)

    def command_flange(self, T: np.ndarray) -> None:
        self.setpoint = T


def _data(rng: np.random.Generator):
    t = np.arange(N_TICKS) * 1e-3
    a = 2 * np.pi * t / 4.0
    T_bt = se3.from_rotvec(
        np.stack([0.2 * np.sin(a), 0.1 + 0 * a, 0.3 * np.cos(a)], 1),
        np.stack([0.4 + 0.03 * np.sin(a), 0.1 * a / a.max(), 0.3 + 0 * a], 1),
    )
    T_cam_base = se3.from_rotvec([2.8, 0.1, 0.2], [-0.3, 0.1, 0.9])
    T_true = T_cam_base @ se3.from_rotvec([0.003, 0.0, -0.002], [0.002, -0.003, 0.001]) @ T_bt
    Z = T_true.copy()
    Z[:, :3, 3] += rng.normal(scale=3e-4, size=(N_TICKS, 3))
    Z[:, :3, :3] = Z[:, :3, :3] @ Rotation.from_rotvec(rng.normal(scale=2e-3, size=(N_TICKS, 3))).as_matrix()
    T_ref = T_cam_base @ T_bt  # reference tool poses in the camera frame
    return t, T_bt, T_cam_base, Z, T_ref


def _frame_at(k: int) -> int | None:
    """Index of the frame delivered at tick k (captured LATENCY_TICKS earlier), if any."""
    kc = k - LATENCY_TICKS
    return kc if kc >= 0 and kc % FRAME_EVERY == 0 else None


def _time_ticks(tick, n: int = N_TICKS) -> tuple[np.ndarray, np.ndarray]:
    times = np.empty(n)
    frames = np.zeros(n, dtype=bool)
    for k in range(n):
        frames[k] = _frame_at(k) is not None
        t0 = time.perf_counter_ns()
        tick(k)
        times[k] = (time.perf_counter_ns() - t0) * 1e-3
    return times, frames


def ours(data):
    t, T_bt, T_cam_base, Z, T_ref = data
    kf = DualRateKalman()
    pbvs = PBVS(se3.make(None, [0.0, 0.0, 0.1]))
    drv = _NullDriver()
    twists = reference_twists(T_ref, 1e-3)  # precomputed per primitive, as the executor does
    kf.predict(t[0], T_bt[0])
    kf.reset(T_cam_base @ T_bt[0])

    def tick(k: int) -> None:
        kf.predict(t[k], T_bt[k])
        kc = _frame_at(k)
        if kc is not None:
            kf.update(t[kc], Z[kc])
        cmd = pbvs.step(1e-3, kf.T_cam_tool, T_ref[k], T_bt[k], twists[k])
        drv.command_flange(cmd)

    return _time_ticks(tick)


def scipy_tick(data):
    """The same tick with se3's scipy-based log/exp and Rotation objects per call."""
    _, T_bt, T_cam_base, Z, T_ref = data
    state = {"T": T_cam_base @ T_bt[0], "P": PAPER_R.copy(), "hist": {}, "v": np.zeros(6)}
    Q_rate = PAPER_Q * 30.0
    drv = _NullDriver()
    T_tool_ee = se3.inv(se3.make(None, [0.0, 0.0, 0.1]))

    def tick(k: int) -> None:
        if k > 0:
            state["T"] = state["T"] @ se3.inv(T_bt[k - 1]) @ T_bt[k]
            state["P"] = state["P"] + Q_rate * 1e-3
        state["hist"][k] = T_bt[k]
        state["hist"].pop(k - 200, None)
        kc = _frame_at(k)
        if kc is not None:
            z = Z[kc] @ se3.inv(state["hist"][kc]) @ T_bt[k]
            T = state["T"]
            y = np.concatenate([z[:3, 3] - T[:3, 3], Rotation.from_matrix(T[:3, :3].T @ z[:3, :3]).as_rotvec()])
            P = state["P"]
            K = P @ np.linalg.inv(P + PAPER_R)
            dx = K @ y
            T = T.copy()
            T[:3, 3] += dx[:3]
            T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(dx[3:]).as_matrix()
            state["T"], state["P"] = T, (np.eye(6) - K) @ P
        E = se3.inv(state["T"]) @ T_ref[k]
        e = np.concatenate([E[:3, 3], Rotation.from_matrix(E[:3, :3]).as_rotvec()])
        v = 8.0 * e
        step = se3.make(Rotation.from_rotvec(v[3:] * 1e-3), v[:3] * 1e-3)
        drv.command_flange(T_bt[k] @ step @ T_tool_ee)

    return _time_ticks(tick)


def filterpy_tick(data):
    """filterpy's KalmanFilter: predict every tick, update on frame ticks, on a plain 6-vector."""
    Z = data[3]
    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.F, kf.H, kf.Q, kf.R = np.eye(6), np.eye(6), PAPER_Q * 30.0 * 1e-3, PAPER_R.copy()
    zs = se3.to_vec(Z)

    def tick(k: int) -> None:
        kf.predict()
        kc = _frame_at(k)
        if kc is not None:
            kf.update(zs[kc])

    return _time_ticks(tick)


def _summary(
    name: str, times: np.ndarray, frames: np.ndarray, ours: dict[str, float] | None = None
) -> dict[str, float]:
    """Print one row; for a baseline row, also how many times slower than ours it is (median)."""
    s = {
        "median": float(np.median(times)),
        "p99": float(np.percentile(times, 99)),
        "frame_median": float(np.median(times[frames])),
    }
    line = (
        f"{name:<44} median {s['median']:7.1f} us   p99 {s['p99']:7.1f} us"
        f"   frame ticks median {s['frame_median']:7.1f} us"
    )
    if ours is not None:
        line += f"   ours faster x{s['median'] / ours['median']:5.2f}"
    print(line)
    return s


def main() -> None:
    data = _data(np.random.default_rng(0))
    with threadpool_limits(1):
        for _ in range(2):  # warm-up round, then the measured round
            t_ours = ours(data)
            t_fp = filterpy_tick(data)
            t_sp = scipy_tick(data)
    s = _summary("control tick (ours: KF + PBVS + command)", *t_ours)
    _summary("filterpy KalmanFilter predict/update only", *t_fp, ours=s)
    _summary("same tick with scipy Rotation (se3)", *t_sp, ours=s)
    print(f"goal: median <= 50 us -> {'met' if s['median'] <= 50 else 'NOT met'} ({s['median']:.1f} us)")


if __name__ == "__main__":
    main()
