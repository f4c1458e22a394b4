"""DH kinematics of the simulated arms: forward kinematics, Jacobian, inverse kinematics, as-built errors."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.sim.kinematics import as_built, dh_table, registered_error_m, solve_ik

TOOL = se3.make(t=[0.0, 0.0, 0.15])


@pytest.mark.parametrize(("kind", "height"), [("iiwa14", 1.306), ("lwr4+", 1.1785)])
def test_zero_configuration_points_straight_up(kind, height):
    T = dh_table(kind).fk(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, height], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


def test_jacobian_matches_finite_differences(rng):
    t = dh_table("iiwa14")
    q = rng.uniform(-1.5, 1.5, 7)
    T0, J = t.jacobian(q)
    h = 1e-7
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        T1 = t.fk(q + dq)
        np.testing.assert_allclose((T1[:3, 3] - T0[:3, 3]) / h, J[:3, i], atol=1e-6)
        w = se3.to_vec(se3.make(T1[:3, :3] @ T0[:3, :3].T))[3:] / h
        np.testing.assert_allclose(w, J[3:, i], atol=1e-6)


def test_ik_round_trip_and_residual(rng):
    t = dh_table("lwr4+")
    for _ in range(5):
        q = rng.uniform(-1.2, 1.2, 7)
        res = solve_ik(t, t.fk(q), q + rng.normal(0, 0.2, 7))
        assert res.ok(1e-5, 1e-4)
        assert se3.translation_distance(t.fk(res.q), t.fk(q)) < 1e-5


def test_ik_reports_an_unreachable_target():
    t = dh_table("iiwa14")
    res = solve_ik(t, se3.make(t=[2.0, 0.0, 0.5]), np.full(7, 0.3))
    assert not res.ok()
    assert res.position_error_m > 0.5


def test_unknown_arm_type():
    with pytest.raises(InvalidInputError, match="unknown arm type"):
        dh_table("ur5")


def test_as_built_error_has_the_configured_size_and_is_seeded():
    t = dh_table("iiwa14")
    home = np.array([0.2, 0.6, 0.0, -1.5, 0.0, 0.9, 0.0])
    q_ref = home + np.random.default_rng(0).uniform(-0.25, 0.25, (40, 7))
    truth = as_built(t, np.random.default_rng(5), 0.005, q_ref, TOOL)
    assert registered_error_m(t, truth, q_ref, TOOL) == pytest.approx(0.005, rel=2e-3)
    q_new = home + np.random.default_rng(1).uniform(-0.25, 0.25, (40, 7))
    assert registered_error_m(t, truth, q_new, TOOL) == pytest.approx(0.005, rel=0.3)
    again = as_built(t, np.random.default_rng(5), 0.005, q_ref, TOOL)
    np.testing.assert_array_equal(again.d, truth.d)
    np.testing.assert_array_equal(again.theta, truth.theta)
    other = as_built(t, np.random.default_rng(6), 0.005, q_ref, TOOL)
    assert not np.allclose(other.d, truth.d)
    assert as_built(t, np.random.default_rng(5), 0.0, q_ref, TOOL) is t


@pytest.mark.parametrize("kind", ["iiwa14", "lwr4+"])
def test_scalar_chain_equals_the_link_products(kind):
    """frames/fk/jacobian (scalar arithmetic) against the product of the 4x4 link transforms, on an as-built
    table (every DH parameter non-zero) and random joint vectors: equal to round-off."""
    rng = np.random.default_rng(11)
    t = dh_table(kind).perturbed(rng, 2e-3, 1e-3)
    for _ in range(50):
        q = rng.uniform(-3.0, 3.0, 7)
        F = [np.eye(4)]
        for i in range(7):
            F.append(F[-1] @ t.link_transform(i, q[i]))
        F = np.stack(F)
        np.testing.assert_allclose(t.frames(q), F, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.fk(q), F[-1], rtol=0, atol=1e-12)
        T, J = t.jacobian(q)
        np.testing.assert_allclose(T, F[-1], rtol=0, atol=1e-12)
        z, p = F[:-1, :3, 2], F[:-1, :3, 3]
        J_ref = np.vstack([np.cross(z, F[-1, :3, 3] - p).T, z.T])
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-12)


def test_ik_converges_from_a_half_turn_away():
    """A target rotated by nearly pi about the flange axis goes through the log map's half-turn branch."""
    t = dh_table("iiwa14")
    q = np.array([0.2, 0.6, 0.0, -1.5, 0.0, 0.9, 0.0])
    target = t.fk(q) @ se3.from_rotvec([0.0, 0.0, np.pi - 1e-4])
    res = solve_ik(t, target, q)
    assert res.ok(1e-6, 1e-5)
    np.testing.assert_allclose(t.fk(res.q), target, atol=1e-5)
