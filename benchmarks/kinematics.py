"""Kinematics benchmarks: the arms' forward kinematics, Jacobian and the inverse-kinematics solve that
:meth:`~visuoteach.sim.robot.SimRobot.command_flange` runs for every robot at every 1 ms tick.

Run: ``PYTHONPATH=src python benchmarks/kinematics.py``. Medians; the baseline is the previous
implementation (4x4 numpy products per link, numpy for the error and its clipping), kept below verbatim
and run in the same process on the same joint vectors and targets. The last lines check that both give
the same answers (round-off).
"""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from _timing import median_time_s, report
from visuoteach.geometry import se3
from visuoteach.sim.kinematics import DHTable, dh_table, solve_ik


# -- the baseline: the implementation before the scalar chain ---------------------------------------------
def ref_frames(tab: DHTable, q: np.ndarray) -> np.ndarray:
    th = tab.theta + np.asarray(q, dtype=float)
    ct, st = np.cos(th), np.sin(th)
    ca, sa = np.cos(tab.alpha), np.sin(tab.alpha)
    n = tab.n_joints
    L = np.zeros((n, 4, 4))
    L[:, 0, 0], L[:, 0, 1], L[:, 0, 2], L[:, 0, 3] = ct, -st * ca, st * sa, tab.a * ct
    L[:, 1, 0], L[:, 1, 1], L[:, 1, 2], L[:, 1, 3] = st, ct * ca, -ct * sa, tab.a * st
    L[:, 2, 1], L[:, 2, 2], L[:, 2, 3] = sa, ca, tab.d
    L[:, 3, 3] = 1.0
    out = np.empty((n + 1, 4, 4))
    out[0] = np.eye(4)
    for i in range(n):
        np.matmul(out[i], L[i], out=out[i + 1])
    return out


def ref_jacobian(tab: DHTable, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = ref_frames(tab, q)
    z = F[:-1, :3, 2]
    r = F[-1, :3, 3] - F[:-1, :3, 3]
    J = np.empty((6, tab.n_joints))
    J[0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
    J[1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
    J[2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
    J[3:] = z.T
    return F[-1], J


def _ref_rotvec(R: np.ndarray) -> np.ndarray:
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * np.linalg.norm(w)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    angle = np.arctan2(s, c)
    if angle < 1e-9:
        return 0.5 * w
    if angle > np.pi - 1e-3:
        return se3.to_vec(se3.make(R))[3:]
    return (angle / (2.0 * s)) * w


def ref_solve_ik(tab, T_base_ee, q0, *, max_iter=200, damping=1e-3, nullspace_gain=0.05, max_step_rad=None,
                 tol_m=1e-6, tol_rad=1e-5, q_rest=None):  # fmt: skip
    q = np.asarray(q0, dtype=float).copy()
    q_seed = q.copy() if q_rest is None else np.asarray(q_rest, dtype=float)
    R_t, p_t = T_base_ee[:3, :3], T_base_ee[:3, 3]
    lam2 = damping**2
    best = (np.inf, q.copy(), np.inf, np.inf)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        T, J = ref_jacobian(tab, q)
        e_p = p_t - T[:3, 3]
        e_r = _ref_rotvec(R_t @ T[:3, :3].T)
        ep, er = float(np.linalg.norm(e_p)), float(np.linalg.norm(e_r))
        score = ep + 0.1 * er
        if score < best[0]:
            best = (score, q.copy(), ep, er)
        if ep < tol_m and er < tol_rad:
            break
        e = np.concatenate([np.clip(e_p, -0.1, 0.1), np.clip(e_r, -0.5, 0.5)])
        JJt = J @ J.T
        y = np.linalg.solve(JJt + lam2 * np.eye(6), e)
        dq = J.T @ y
        pull = q_seed - q
        ns = nullspace_gain * (pull - J.T @ np.linalg.solve(JJt + 1e-9 * np.eye(6), J @ pull))
        if max_step_rad is not None:
            limit = max_step_rad + float(np.linalg.norm(dq))
            n_ns = float(np.linalg.norm(ns))
            if n_ns > limit:
                ns *= limit / n_ns
        dq += ns
        q = q + dq
    _, q_best, ep, er = best
    return q_best, ep, er, it


# -- the cases ------------------------------------------------------------------------------------------
def _servo_commands(tab: DHTable, rng: np.random.Generator, n: int):
    """``n`` servo-sized commands: a flange target 0.02 mm and 0.01 mrad from the pose at a random seed
    (what one 1 ms tick of a servo asks), with the rest posture a little away from the seed."""
    home = np.array([0.2, 0.6, 0.0, -1.5, 0.0, 0.9, 0.0])
    out = []
    for _ in range(n):
        q0 = home + rng.uniform(-0.4, 0.4, 7)
        T = tab.fk(q0) @ se3.from_rotvec(rng.normal(0, 1e-5, 3), rng.normal(0, 2e-5, 3))
        out.append((T, q0, q0 + rng.normal(0, 0.05, 7)))
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    tab = dh_table("iiwa14").perturbed(rng, 1e-3, 5e-4)  # an as-built table: every DH parameter non-zero
    qs = rng.uniform(-1.5, 1.5, (50, 7))
    cmds = _servo_commands(tab, rng, 50)
    big = [(tab.fk(q + rng.normal(0, 0.3, 7)), q, q) for q in qs[:20]]  # programmed moves (many iterations)

    def each(fn, cases):
        return lambda: [fn(*c) for c in cases]

    with threadpool_limits(1):
        t_new = median_time_s(each(tab.frames, [(q,) for q in qs]), repeat=30) / len(qs)
        t_old = median_time_s(each(lambda q: ref_frames(tab, q), [(q,) for q in qs]), repeat=30) / len(qs)
        report("frames (8 poses)", t_new, t_old, "4x4 numpy products")
        t_new = median_time_s(each(tab.jacobian, [(q,) for q in qs]), repeat=30) / len(qs)
        t_old = median_time_s(each(lambda q: ref_jacobian(tab, q), [(q,) for q in qs]), repeat=30) / len(qs)
        report("jacobian", t_new, t_old, "4x4 numpy products")

        def new_ik(T, q0, rest):
            return solve_ik(tab, T, q0, q_rest=rest, max_step_rad=2e-4)

        def old_ik(T, q0, rest):
            return ref_solve_ik(tab, T, q0, q_rest=rest, max_step_rad=2e-4)

        t_new = median_time_s(each(new_ik, cmds), repeat=20) / len(cmds)
        t_old = median_time_s(each(old_ik, cmds), repeat=20) / len(cmds)
        iters = np.mean([new_ik(*c).iterations for c in cmds])
        report(f"solve_ik, servo command ({iters:.1f} it)", t_new, t_old, "previous solve_ik")
        t_new = median_time_s(each(lambda T, q0, r: solve_ik(tab, T, q0), big), repeat=10) / len(big)
        t_old = median_time_s(each(lambda T, q0, r: ref_solve_ik(tab, T, q0), big), repeat=10) / len(big)
        iters = np.mean([solve_ik(tab, T, q0).iterations for T, q0, _ in big])
        report(f"solve_ik, large move ({iters:.1f} it)", t_new, t_old, "previous solve_ik")

    # Same answers.
    d_frames = max(np.abs(tab.frames(q) - ref_frames(tab, q)).max() for q in qs)
    d_jac = max(np.abs(tab.jacobian(q)[1] - ref_jacobian(tab, q)[1]).max() for q in qs)
    d_q, d_it = 0.0, 0
    for T, q0, rest in cmds + big:
        a = solve_ik(tab, T, q0, q_rest=rest, max_step_rad=2e-4)
        b = ref_solve_ik(tab, T, q0, q_rest=rest, max_step_rad=2e-4)
        d_q, d_it = max(d_q, float(np.abs(a.q - b[0]).max())), max(d_it, abs(a.iterations - b[3]))
    print(f"max |difference| to the baseline: frames {d_frames:.1e}, jacobian {d_jac:.1e}, IK q {d_q:.1e} rad, "
          f"iterations {d_it}")  # fmt: skip


if __name__ == "__main__":
    main()
