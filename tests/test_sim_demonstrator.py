"""The simulated demonstrator: Table I cycles, variability where the paper says, tremor, hands that unwind,
seeded runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visuoteach.demo.events import holder_timeline
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.sim.demonstrator import DemonstratorConfig, demonstrate, presenting_mandrel_poses, roll_rad
from visuoteach.vision.sewing import load_sewing_objects

DESIGN, NEEDLE = load_sewing_objects()
CFG = DemonstratorConfig(rate_hz=200.0)
T_WORLD_STITCH = se3.from_rotvec([0.0, 0.0, 0.4], [0.05, -0.02, 0.25])
N_CYCLES = 5
PAIRS = [0, 1, 2, 9, 17]


@pytest.fixture(scope="module")
def demo():
    M = presenting_mandrel_poses(DESIGN, T_WORLD_STITCH, PAIRS)
    return demonstrate(DESIGN, NEEDLE, N_CYCLES, M, seed=7, pairs=PAIRS, config=CFG)


TABLE_I = [
    ({"driver_a": "closed", "driver_b": "open"}, "driver_a"),  # 1 (a, b)
    ({"driver_a": "closed", "driver_b": "closed"}, "driver_a"),  # 2 (c)
    ({"driver_a": "open", "driver_b": "closed"}, "driver_b"),  # 3 (d, e)
    ({"driver_a": "closed", "driver_b": "closed"}, "driver_b"),  # 4 (f)
    ({"driver_a": "closed", "driver_b": "open"}, "driver_a"),  # 5 (g)
]


def test_events_give_the_five_primitives_of_table_i_per_cycle(demo):
    timeline = holder_timeline(demo.events, demo.initial_states, demo.initial_holder)
    assert len(demo.events) == 4 * N_CYCLES
    for i in range(N_CYCLES):
        t0, t1 = demo.cycle_window(i)
        # The state in force at the cycle's start, then after each event inside the cycle.
        start = [s for s in timeline if s[0] <= t0][-1]
        inside = [s for s in timeline if t0 < s[0] < t1]
        got = [(states, holder) for _, states, holder in [start, *inside]]
        assert got == TABLE_I, f"cycle {i}"
        # The events sit on the ground-truth primitive boundaries.
        np.testing.assert_allclose([s[0] for s in inside], demo.primitive_bounds[i, 1:5])
    assert np.all(np.diff(demo.primitive_bounds.ravel()) >= 0)


def test_every_demonstrated_stitch_passes_the_sewing_check(demo):
    results = demo.check(NEEDLE)
    assert [r.pair_index for r in results] == PAIRS
    for r in results:
        assert r.success, r.detail
        assert 0 < r.min_clearance_m < demo.geometry.clearance_m
        # Jaws close within tremor and grasp error of the wire: well inside the 1 mm tolerance.
        assert len(r.handover_offsets_m) == 2 and max(r.handover_offsets_m) < 0.8e-3


def test_needle_moves_with_its_holder(demo):
    timeline = holder_timeline(demo.events, demo.initial_states, demo.initial_holder)
    change_t = np.array([s[0] for s in timeline[1:]])
    k = np.searchsorted(change_t, demo.times, side="right")  # state index in force at each sample
    tools = demo.tool_poses
    for j, (_, states, holder) in enumerate(timeline):
        sel = k == j
        if not sel.any():
            continue
        # The grasp of this cycle: the relative pose is constant while a jaw is closed.
        for tool in ("driver_a", "driver_b"):
            if states[tool] != "closed":
                continue
            rel = se3.inv(tools[tool][sel]) @ demo.T_world_needle[sel]
            assert np.abs(rel - rel[0]).max() < 1e-9, (j, tool)
        assert holder is not None
    # holder_at names the holder per sample: A through primitives 1-2 and 5, B through 3-4.
    pb = demo.primitive_bounds[0]
    mids = 0.5 * (pb[:-1] + pb[1:])
    assert demo.holder_at(mids) == ["driver_a", "driver_a", "driver_b", "driver_b", "driver_a"]
    # The recorded grasps are those relative poses, and A's grasp changes from cycle to cycle.
    for i in range(N_CYCLES):
        t_c = demo.primitive_bounds[i, 1]
        j = int(np.searchsorted(demo.times, t_c))
        np.testing.assert_allclose(
            se3.inv(demo.T_world_driver_b[j]) @ demo.T_world_needle[j], demo.T_tool_needle_b[i], atol=1e-12
        )
        np.testing.assert_allclose(
            se3.inv(demo.T_world_driver_a[j]) @ demo.T_world_needle[j], demo.T_tool_needle_a[i], atol=1e-12
        )
    np.testing.assert_allclose(demo.T_tool_needle_a[1:], demo.T_tool_needle_a_regrasp[:-1])
    grasp_angles = np.arctan2(demo.T_tool_needle_a[:, 1, 0], demo.T_tool_needle_a[:, 0, 0])
    assert np.std(grasp_angles) > 0.01


def test_motion_is_smooth_and_continuous(demo):
    for name, T in demo.bodies().items():
        assert np.all(np.isfinite(T)), name
        step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) * CFG.rate_hz
        assert step.max() < 0.3, f"{name}: {step.max():.3f} m/s"  # a hand, not a jump
        np.testing.assert_allclose(
            T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.broadcast_to(np.eye(3), (len(T), 3, 3)), atol=1e-9
        )


def test_drivers_shafts_stay_off_the_mandrel(demo):
    # The shaft runs back from the jaws along -z of the tool frame, across the mandrel's top (axial pairs).
    behind = np.linspace(0.0, 0.15, 151)
    for tool, T in demo.tool_poses.items():
        T_m = se3.inv(demo.T_world_mandrel) @ T
        axis = T_m[:, None, :3, 3] - behind[None, :, None] * T_m[:, None, :3, 2]
        gap = np.hypot(axis[..., 0], axis[..., 1]) - DESIGN.outer_radius_m
        gap = np.where(np.abs(axis[..., 2]) < DESIGN.length_m / 2, gap, np.inf)
        # The jaws (the first 11 mm, thin) hold the wire 0.7 mm above the surface at the handover (grasp 0.2
        # rad from the ends, needle centre 1.47 mm up), less the person's grasp variation; the shaft beyond
        # (radius 2.5 mm in the sim) crosses over the mandrel's top, which falls away beneath it. (The jaws'
        # own thickness is not modelled: the sewing check judges the wire.)
        assert gap[:, behind < 0.011].min() > 0.1e-3, tool
        assert gap[:, behind >= 0.011].min() > 3.5e-3, tool
        assert gap[:, behind >= 0.02].min() > 6e-3, tool


def test_moves_between_far_pairs_go_around_a_fixed_mandrel():
    # Opposite sides and another ring, the mandrel not turning: the person walks the needle around it.
    d = demonstrate(DESIGN, NEEDLE, 3, np.eye(4), seed=11, pairs=[0, 4, 12], config=CFG)
    assert all(r.success for r in d.check())
    for T in d.tool_poses.values():
        jaw = T[:, :3, 3]
        inside = (np.hypot(jaw[:, 0], jaw[:, 1]) < DESIGN.outer_radius_m) & (np.abs(jaw[:, 2]) < DESIGN.length_m / 2)
        assert not inside.any()


def _stitch_frame_tip(demo, i, t):
    """The needle tip in cycle i's stitch frame at times t, shape (len(t), 3)."""
    P = demo.poses_at(t)
    T_sn = se3.inv(P["mandrel"] @ DESIGN.T_mandrel_stitch(int(demo.pairs[i]))) @ P["needle"]
    return se3.transform_points(T_sn, NEEDLE.tip)


def test_spread_is_large_approaching_and_small_piercing(demo):
    phase = np.linspace(0.05, 0.95, 40)
    approach = np.stack(
        [
            _stitch_frame_tip(demo, i, demo.step_bounds[i, 0] + phase * np.diff(demo.step_bounds[i, :2]))
            for i in range(N_CYCLES)
        ]
    )
    insert = np.stack(
        [
            _stitch_frame_tip(demo, i, demo.insert_bounds[i, 0] + phase * np.diff(demo.insert_bounds[i]))
            for i in range(N_CYCLES)
        ]
    )
    spread_approach = np.linalg.norm(approach.std(axis=0), axis=1).mean()
    spread_insert = np.linalg.norm(insert.std(axis=0), axis=1).mean()
    assert spread_approach > 2e-3  # millimetres while approaching
    assert spread_insert < 0.1e-3  # tens of micrometres while piercing
    assert spread_approach > 30 * spread_insert


def test_free_moves_vary_by_centimetres_as_the_speed_schedule_needs(demo):
    # The speed schedule's spread (the largest standard deviation of the position across demonstrations)
    # exceeds its fast threshold mid-approach, as a person's hand path varies between repetitions, and
    # stays far below its slow threshold while piercing.
    from visuoteach.learn.schedule import DEFAULT_THRESHOLDS

    phase = np.linspace(0.05, 0.95, 40)

    def spread(bounds):
        tips = np.stack(
            [_stitch_frame_tip(demo, i, bounds[i, 0] + phase * (bounds[i, 1] - bounds[i, 0])) for i in range(N_CYCLES)]
        )
        return np.array([np.sqrt(np.linalg.eigvalsh(np.cov(tips[:, k].T))[-1]) for k in range(len(phase))])

    approach, insert = spread(demo.step_bounds[:, :2]), spread(demo.insert_bounds)
    assert approach.max() > DEFAULT_THRESHOLDS.fast_translation_m
    assert approach[-3:].max() < 1e-3  # settled before the needle arrives
    assert insert.max() < 0.1 * DEFAULT_THRESHOLDS.slow_translation_m


def test_tremor_is_physiological(demo):
    # B rests, untouched, through step (a) of the first cycle: what moves it is tremor.
    t0, t1 = demo.step_bounds[0, 0], demo.step_bounds[0, 1]
    sel = (demo.times >= t0) & (demo.times < t1)
    p = demo.T_world_driver_b[sel, :3, 3]
    p = p - p.mean(axis=0)
    rms = np.sqrt((p**2).mean(axis=0))
    assert np.all((rms > 0.1e-3) & (rms < 0.3e-3)), rms
    spec = np.abs(np.fft.rfft(p, axis=0)) ** 2
    f = np.fft.rfftfreq(len(p), 1.0 / CFG.rate_hz)
    in_band = spec[(f >= 7.5) & (f <= 12.5)].sum() / spec.sum()
    assert in_band > 0.9


def test_mandrel_presents_each_pair_at_the_same_place(demo):
    for i in range(N_CYCLES):
        t = np.linspace(demo.primitive_bounds[i, 0] + 1e-3, demo.primitive_bounds[i, 4] - 1e-3, 7)
        M = demo.poses_at(t)["mandrel"]
        W = M @ DESIGN.T_mandrel_stitch(int(demo.pairs[i]))
        np.testing.assert_allclose(W, np.broadcast_to(T_WORLD_STITCH, W.shape), atol=1e-7)


def test_poses_at_interpolates_the_samples(demo):
    j = 1234
    P = demo.poses_at(demo.times[[j, j + 1]])
    np.testing.assert_allclose(P["needle"][0], demo.T_world_needle[j], atol=1e-12)
    mid = demo.poses_at(0.5 * (demo.times[j] + demo.times[j + 1]))["driver_a"][0]
    np.testing.assert_allclose(
        mid[:3, 3], 0.5 * (demo.T_world_driver_a[j, :3, 3] + demo.T_world_driver_a[j + 1, :3, 3])
    )


def test_tool_pose_records_are_the_truth_in_the_camera_frame(demo):
    T_cam_world = se3.from_rotvec([np.pi, 0.0, 0.0], [0.0, 0.0, 0.3])
    t = demo.times[[100, 2000]]
    recs = demo.tool_pose_records(t, T_cam_world)
    assert [(r.t, r.tool) for r in recs] == [(tq, k) for tq in t for k in ("driver_a", "driver_b", "mandrel")]
    assert all(r.ok for r in recs)
    np.testing.assert_allclose(recs[4].T_cam_tool, T_cam_world @ demo.T_world_driver_b[2000], atol=1e-12)


def test_seeded_runs_are_identical():
    M = np.eye(4)
    cfg = DemonstratorConfig(rate_hz=100.0)
    a = demonstrate(DESIGN, NEEDLE, 2, M, seed=3, config=cfg)
    b = demonstrate(DESIGN, NEEDLE, 2, M, seed=3, config=cfg)
    c = demonstrate(DESIGN, NEEDLE, 2, M, seed=4, config=cfg)
    for name, T in a.bodies().items():
        np.testing.assert_array_equal(T, b.bodies()[name])
    assert a.events == b.events
    np.testing.assert_array_equal(a.T_tool_needle_b, b.T_tool_needle_b)
    assert a.events != c.events


def test_bad_inputs():
    with pytest.raises(InvalidInputError, match="n_cycles"):
        demonstrate(DESIGN, NEEDLE, 0, np.eye(4))
    with pytest.raises(InvalidInputError, match="pairs"):
        demonstrate(DESIGN, NEEDLE, 2, np.eye(4), pairs=[0, 99])
    with pytest.raises(InvalidInputError, match="T_world_mandrel"):
        demonstrate(DESIGN, NEEDLE, 2, np.eye(4)[None].repeat(3, 0))
    with pytest.raises(InvalidInputError, match="rate_hz"):
        DemonstratorConfig(rate_hz=30.0)
    with pytest.raises(InvalidInputError, match="insert_s"):
        DemonstratorConfig(insert_s=0.0)
    with pytest.raises(InvalidInputError, match="via_m"):
        DemonstratorConfig(via_m=-0.001)


def test_hands_unwind_so_stitches_repeat_without_winding_up(demo):
    """Each driver's roll about its shaft over a stitch is near zero (the insert and the pull-through turn
    them by 160-200 degrees; the way back undoes it rather than going on round), over five stitches too."""
    for tool, T in demo.tool_poses.items():
        for i in range(N_CYCLES):
            t0, t1 = demo.cycle_window(i)
            Tc = T[(demo.times >= t0) & (demo.times <= t1)]
            assert abs(roll_rad(Tc)) < np.radians(15.0), (tool, i, np.degrees(roll_rad(Tc)))
            steps = np.swapaxes(Tc[:-1, :3, :3], 1, 2) @ Tc[1:, :3, :3]
            cum = np.cumsum(np.arctan2(steps[:, 1, 0], steps[:, 0, 0]))  # roll about z, step by step
            assert np.radians(120.0) < np.ptp(cum) < np.radians(230.0), (tool, i)  # well inside joint 7's 350
        assert abs(roll_rad(T)) < np.radians(20.0), tool


def test_roll_rad_counts_whole_turns():
    T = se3.make(Rotation.from_rotvec(np.outer(np.linspace(0.0, 3 * np.pi, 300), [0.0, 0.0, 1.0])).as_matrix())
    assert roll_rad(T) == pytest.approx(3 * np.pi)
    assert roll_rad(T[::-1]) == pytest.approx(-3 * np.pi)
    assert roll_rad(T[:1]) == 0.0
