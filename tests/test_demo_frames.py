"""Object-centric frames on synthetic sewing with known ground truth."""

from __future__ import annotations

import numpy as np

from visuoteach.demo.frames import grasps, object_centric
from visuoteach.demo.segment import segment
from visuoteach.demo.synthetic import T_A_NEEDLE, T_B_NEEDLE, T_CAM_MANDREL, sewing_demo
from visuoteach.geometry import se3


def test_frames_and_grasps(rng):
    d = sewing_demo(rng, n_per_primitive=80, noise_m=0.0, noise_rad=0.0)
    segs = segment(d)
    G = grasps(d, segs)
    np.testing.assert_allclose(G[0], T_A_NEEDLE, atol=1e-12)
    # B's grasp is not in the metadata: it is found at the hand-over, exactly without noise.
    np.testing.assert_allclose(G[2], T_B_NEEDLE, atol=1e-9)
    np.testing.assert_allclose(G[4], T_A_NEEDLE, atol=1e-9)
    st = object_centric(d, segs[0], G[0])
    assert (st["A"].subject, st["A"].frame) == ("needle", "mandrel")
    assert (st["B"].subject, st["B"].frame) == ("B", "needle")
    assert st["mandrel"].static and st["mandrel"].frame == "cam"
    # Needle in the mandrel frame = inv(T_cam_mandrel) T_cam_A T_A_needle.
    T_cam_A = d.pose_at("A", st["A"].times)
    np.testing.assert_allclose(st["A"].T, se3.inv(T_CAM_MANDREL) @ T_cam_A @ T_A_NEEDLE, atol=1e-12)
    # While B holds (primitive 2, both closed), B is fixed in the needle frame at inv(T_B_needle).
    st2 = object_centric(d, segs[1], G[1])
    np.testing.assert_allclose(st2["B"].T, np.broadcast_to(se3.inv(T_B_NEEDLE), st2["B"].T.shape), atol=1e-9)
    st3 = object_centric(d, segs[2], G[2])
    assert (st3["B"].subject, st3["A"].frame) == ("needle", "needle")
    # Primitive 4 barely moves: both drivers are static holds in the mandrel frame.
    st4 = object_centric(d, segs[3], G[3])
    assert st4["A"].static and st4["B"].static and st4["A"].frame == "mandrel"


def test_missing_grasp_is_an_error(rng):
    import pytest

    from visuoteach.errors import InvalidInputError

    d = sewing_demo(rng, n_per_primitive=40)
    d = d.with_metadata(grasps=[])
    with pytest.raises(InvalidInputError, match=r"no grasp T_tool_object for holder 'A' at t=1\.000 s"):
        grasps(d, segment(d))
