"""SE(3) algebra against numpy/scipy oracles, with hypothesis properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
unit3 = arrays(np.float64, 3, elements=finite).filter(lambda v: np.linalg.norm(v) > 1e-3)


@st.composite
def poses(draw, near_pi: bool | None = None):
    axis = draw(unit3)
    axis = axis / np.linalg.norm(axis)
    if near_pi is None:
        near_pi = draw(st.booleans())
    if near_pi:
        angle = np.pi - draw(st.floats(0.0, 1e-3))
    else:
        angle = draw(st.floats(0.0, np.pi))
    t = draw(arrays(np.float64, 3, elements=st.floats(-2.0, 2.0)))
    return se3.from_rotvec(axis * angle, t)


def _hat6(xi):
    """The 4x4 matrix of a twist [rho, omega], for scipy's expm/logm."""
    W = np.zeros((4, 4))
    w = xi[3:]
    W[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    W[:3, 3] = xi[:3]
    return W


@settings(max_examples=200, deadline=None)
@given(poses())
def test_inverse_is_identity(T):
    np.testing.assert_allclose(T @ se3.inv(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.inv(T), np.linalg.inv(T), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(poses())
def test_exp_log_roundtrip(T):
    xi = se3.log(T)
    np.testing.assert_allclose(se3.exp(xi), T, atol=1e-9)
    np.testing.assert_allclose(se3.from_vec(se3.to_vec(T)), T, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(poses(near_pi=False))
def test_exp_matches_matrix_exponential(T):
    xi = se3.log(T)
    if np.linalg.norm(xi[3:]) > np.pi - 1e-2:
        return  # logm picks its own branch at a half turn
    np.testing.assert_allclose(se3.exp(xi), expm(_hat6(xi)), atol=1e-9)
    L = np.real(logm(T))
    np.testing.assert_allclose(xi[:3], L[:3, 3], atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(poses(), poses(), poses())
def test_associativity(A, B, C):
    np.testing.assert_allclose(se3.compose(se3.compose(A, B), C), se3.compose(A, se3.compose(B, C)), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(poses(), poses())
def test_interpolation_endpoints_and_midpoint(A, B):
    np.testing.assert_array_equal(se3.interpolate(A, B, 0.0), A)
    np.testing.assert_array_equal(se3.interpolate(A, B, 1.0), B)
    mid = se3.interpolate(A, B, 0.5)
    # The midpoint is equidistant in rotation and translation.
    np.testing.assert_allclose(se3.rotation_angle(A, mid), se3.rotation_angle(mid, B), atol=1e-9)
    np.testing.assert_allclose(mid[:3, 3], (A[:3, 3] + B[:3, 3]) / 2, atol=1e-12)


def test_interpolate_matches_scipy_slerp(rng):
    A = se3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    B = se3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    s = np.linspace(0, 1, 7)
    from scipy.spatial.transform import Slerp

    ref = Slerp([0, 1], Rotation.from_matrix([A[:3, :3], B[:3, :3]]))(s).as_matrix()
    np.testing.assert_allclose(se3.interpolate(A, B, s)[:, :3, :3], ref, atol=1e-12)


def test_batched_ops_match_loop(rng):
    n = 50
    T = se3.from_rotvec(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    U = se3.from_rotvec(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    np.testing.assert_allclose(se3.inv(T), np.stack([np.linalg.inv(t) for t in T]), atol=1e-12)
    np.testing.assert_allclose(se3.log(T), np.stack([se3.log(t) for t in T]), atol=1e-12)
    p = rng.normal(size=(n, 3))
    ref = np.stack([(t @ np.append(q, 1.0))[:3] for t, q in zip(T, p, strict=True)])
    np.testing.assert_allclose(se3.transform_points(T, p), ref, atol=1e-12)
    ang = se3.rotation_angle(T, U)
    ref_ang = (Rotation.from_matrix(T[:, :3, :3]).inv() * Rotation.from_matrix(U[:, :3, :3])).magnitude()
    np.testing.assert_allclose(ang, ref_ang, atol=1e-10)
    np.testing.assert_allclose(se3.translation_distance(T, U), np.linalg.norm(T[:, :3, 3] - U[:, :3, 3], axis=1))


def test_rotation_angle_precise_at_small_angles():
    T = se3.from_rotvec([1e-9, 0, 0])
    assert se3.rotation_angle(T) == pytest.approx(1e-9, rel=1e-6)


def test_quaternion_roundtrip_xyzw(rng):
    q = Rotation.random(10, random_state=1).as_quat(canonical=True)
    t = rng.normal(size=(10, 3))
    T = se3.from_quat(q, t)
    np.testing.assert_allclose(se3.to_quat(T), q, atol=1e-12)
    # A sign-flipped quaternion is the same rotation.
    np.testing.assert_allclose(se3.from_quat(-q, t), T, atol=1e-12)


def test_resample_hits_samples_and_holds_ends(rng):
    times = np.array([0.0, 1.0, 3.0])
    T = se3.from_rotvec(rng.normal(size=(3, 3)), rng.normal(size=(3, 3)))
    out = se3.resample(times, T, [-1.0, 0.0, 1.0, 2.0, 3.0, 9.0])
    np.testing.assert_allclose(out[[1, 2, 4]], T, atol=1e-12)
    np.testing.assert_allclose(out[0], T[0], atol=1e-12)
    np.testing.assert_allclose(out[5], T[2], atol=1e-12)
    np.testing.assert_allclose(out[3], se3.interpolate(T[1], T[2], 0.5), atol=1e-12)
    with pytest.raises(InvalidInputError):
        se3.resample([0.0, 0.0, 1.0], T, [0.5])


def test_mean_plain_and_robust(rng):
    T_true = se3.from_rotvec([0.3, -0.2, 2.9], [0.1, 0.2, 0.3])
    noise = se3.from_rotvec(rng.normal(scale=0.01, size=(40, 3)), rng.normal(scale=0.001, size=(40, 3)))
    samples = T_true @ noise
    m = se3.mean(samples)
    assert se3.translation_distance(m, T_true) < 1e-3
    assert se3.rotation_angle(m, T_true) < 5e-3
    # 30 % gross outliers: the L2 mean is dragged, the L1 mean is not.
    outliers = se3.from_rotvec(rng.normal(scale=1.0, size=(17, 3)), rng.normal(scale=0.5, size=(17, 3)))
    mixed = np.concatenate([samples, outliers])
    plain, robust = se3.mean(mixed), se3.mean(mixed, robust=True)
    assert se3.translation_distance(robust, T_true) < 2e-3
    assert se3.rotation_angle(robust, T_true) < 1e-2
    assert se3.translation_distance(plain, T_true) > 5 * se3.translation_distance(robust, T_true)


def test_mean_with_weights_selects():
    A, B = se3.from_rotvec([0, 0, 0.5], [1, 0, 0]), se3.from_rotvec([0, 0, -0.5], [0, 1, 0])
    np.testing.assert_allclose(se3.mean(np.stack([A, B]), [1.0, 0.0]), A, atol=1e-12)
    mid = se3.mean(np.stack([A, B]))
    np.testing.assert_allclose(mid, se3.interpolate(A, B, 0.5), atol=1e-9)


@pytest.mark.parametrize(
    "bad",
    [np.eye(3), np.full((4, 4), np.nan), np.diag([1.0, 1.0, -1.0, 1.0]), np.diag([2.0, 1.0, 1.0, 1.0])],
)
def test_as_pose_rejects(bad):
    with pytest.raises(InvalidInputError):
        se3.as_pose(bad)


def test_as_pose_one_pose_checks_as_the_batch_does():
    """The scalar checks of a single (4, 4) pose accept and reject what the batched checks do, with the
    same message, around each tolerance."""
    rng = np.random.default_rng(3)
    T0 = se3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    cases = [T0]
    for r, c, d in [(3, 0, 2e-6), (3, 3, 5e-7), (0, 1, 2e-6), (2, 2, 5e-7), (1, 3, np.inf), (0, 0, np.nan)]:
        T = T0.copy()
        T[r, c] += d
        cases.append(T)
    cases.append(T0 @ np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    outcomes = []
    for T in cases:
        try:
            se3.as_pose(T[None])
            expected = None
        except InvalidInputError as e:
            expected = str(e)
        outcomes.append(expected)
        if expected is None:
            assert se3.as_pose(T) is T
        else:
            with pytest.raises(InvalidInputError) as info:
                se3.as_pose(T)
            assert str(info.value) == expected
    assert outcomes.count(None) == 3  # the pose and the two changes within the tolerance
