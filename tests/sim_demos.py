"""Test helper: the simulated person's demonstrations as ground truth, without vision."""

from __future__ import annotations

import numpy as np

from visuoteach.demo.demonstration import Demonstration
from visuoteach.sim import demonstrate
from visuoteach.sim.layout import T_WORLD_MANDREL
from visuoteach.vision.sewing import load_sewing_objects


def ground_truth_demos(n: int, rate_hz: float = 30.0) -> list[Demonstration]:
    """Demonstrations of stitch 0 as the simulated person does them, sampled at the camera rate, without
    vision (world frame as the camera frame; the model is learnt relative to the mandrel)."""
    design, needle = load_sewing_objects()
    demos = []
    for k in range(n):
        d = demonstrate(design, needle, 1, T_WORLD_MANDREL, seed=k, pairs=[0])
        idx = np.arange(0, len(d.times), round(1.0 / (rate_hz * (d.times[1] - d.times[0]))))
        t, bodies, tools = d.times[idx], d.bodies(), ("driver_a", "driver_b", "mandrel")
        meta = {
            "task": "sewing", "tools": list(tools), "initial_states": dict(d.initial_states),
            "initial_holder": d.initial_holder, "object": "needle", "task_frame": "mandrel",
            "grasps": [{"t": float(t[0]), "tool": "driver_a", "T_tool_object": d.T_tool_needle_a[0]}],
        }  # fmt: skip
        demos.append(
            Demonstration({b: t for b in tools}, {b: bodies[b][idx] for b in tools}, d.events, meta, f"sim[{k}]")
        )
    return demos
