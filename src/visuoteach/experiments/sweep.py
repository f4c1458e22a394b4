"""The main job over many cells: Task 1 and Task 2 on each of N cell seeds, with intervals over the cells.

A figure of one cell is the figure of that cell's draw: its arms' as-built errors, its cameras' noise, its
person's demonstrations, its stitches' draws (grasp, mandrel pose). :func:`run_sweep` runs the main job
(:func:`~visuoteach.experiments.demo.run_demo`) on each seed of a list, with ``stitches`` stitches, and
writes, as each cell ends, its line to ``cells.jsonl`` (a long sweep can be watched and survives a stop),
then ``sweep.json``: per cell the headline figures and every stitch's verdict, and over the cells

- Task 2's success as ``k`` of ``n`` stitches with its 95 % Wilson interval (stitches are the trials;
  the per-cell rates are given too, since stitches of one cell share its arms and model);
- Task 1's servo error per cell, its mean with a 95 % t interval over the cells, and its worst cell;
- the registrations each cell's check flagged, with their reasons.

Every results file carries the command, the commit and the seeds (:func:`~visuoteach.experiments.
provenance.provenance`). The seeds reported must be seeds nobody tuned on: the README lists both.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from visuoteach.errors import InvalidInputError
from visuoteach.experiments.demo import DemoConfig, run_demo
from visuoteach.experiments.provenance import provenance

__all__ = ["SweepConfig", "parse_seeds", "run_sweep", "summarise_cells", "wilson_interval"]


@dataclass(frozen=True)
class SweepConfig:
    """Settings of :func:`run_sweep`.

    Attributes
    ----------
    seeds : tuple of int
        The cells.
    stitches : int
        Task 2's stitches per cell, with the speed schedule.
    constant_stitches : int
        Per cell, stitches also run at constant demonstration speed.
    demo : DemoConfig
        The main job's settings but for the seed and the stitch counts (by default the quick run's set-up
        and Task 1: one trial per mode and registration, the sweep at x2).
    """

    seeds: tuple[int, ...]
    stitches: int = 10
    constant_stitches: int = 0
    demo: DemoConfig = field(default_factory=DemoConfig.quick)

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise InvalidInputError(f"sweep: need distinct cell seeds, got {self.seeds}")
        if self.stitches < 1 or self.constant_stitches < 0:
            raise InvalidInputError(f"sweep: need stitches >= 1, got {self.stitches}")

    def for_cell(self, seed: int) -> DemoConfig:
        """The main job's settings for one cell."""
        d = self.demo
        traj = replace(d.trajectory, demo_seed=seed)
        return replace(
            d,
            setup=replace(d.setup, seed=seed),
            trajectory=traj,
            stitches=self.stitches,
            constant_stitches=self.constant_stitches,
        )


def parse_seeds(text: str) -> tuple[int, ...]:
    """Cell seeds (non-negative) from ``"1000-1009"``, ``"3,5,8"`` or a mix (``"1,4-6"``)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a = int(lo)
            b = int(hi) if hi else a
            if a < 0 or b < a:
                raise ValueError
            out.extend(range(a, b + 1))
    except ValueError:
        raise InvalidInputError(f"cell seeds {text!r}: expected e.g. 1000-1009 or 3,5,8") from None
    if len(set(out)) != len(out):
        raise InvalidInputError(f"cell seeds {text!r}: a seed repeats")
    return tuple(out)


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``k / n`` (scipy's ``binomtest``)."""
    from scipy.stats import binomtest

    if n == 0:
        return float("nan"), float("nan")
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _t_interval(x: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    from scipy import stats

    v = np.asarray([e for e in x if math.isfinite(e)], dtype=float)
    if len(v) < 2:
        return float("nan"), float("nan")
    lo, hi = stats.t.interval(confidence, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    return float(lo), float(hi)


def _value(summary: dict, name: str) -> float:
    r = summary["results"].get(name)
    return float(r["value"]) if r is not None else float("nan")


def _cell_line(seed: int, run_dir: Path) -> dict:
    """One cell's figures from its run's ``summary.json``."""
    s = json.loads((run_dir / "summary.json").read_text())
    sew = s["sections"]["sewing"]
    stitches = [
        {k: st.get(k) for k in ("index", "pair", "success", "reason", "failed_primitive", "detail", "grasp_source")}
        | {"min_clearance_m": (st.get("check") or {}).get("min_clearance_m")}
        | {"start_postures": st.get("start_postures", {})}
        for st in sew["per_stitch"]
    ]
    return {
        "seed": seed,
        "run": str(run_dir),
        "task1_servo_mm": _value(s, "Task 1 servo translation error"),
        "task1_servo_deg": _value(s, "Task 1 servo rotation error"),
        "task1_open_loop_mm": _value(s, "Task 1 open-loop error, task-region registration"),
        "task1_servo_x2_mm": _value(s, "Task 1 servo error at x2 speed"),
        "task1_aborted": _value(s, "Task 1 aborted trials"),
        "stitches": len(stitches),
        "successes": sum(bool(st["success"]) for st in stitches),
        "per_stitch": stitches,
        "cycle_time_s": sew.get("cycle_time_s"),
        "demo_duration_s": sew.get("demo_duration_s"),
        "reference_clearance_m": sew.get("reference_clearance_m", {}),  # the reproduced needle path's own
        "learnt_clearance_m": sew.get("learnt_clearance_m", {}),  # and as learnt, before the design's hold
        "registration": s["sections"].get("registration", {}),
        "registration_checks": s["sections"].get("registration_checks", {}),
    }


def summarise_cells(cells: Sequence[dict]) -> dict:
    """The figures over the cells (see the module docstring)."""
    k = sum(c["successes"] for c in cells)
    n = sum(c["stitches"] for c in cells)
    servo = [c["task1_servo_mm"] for c in cells]
    finite = [e for e in servo if math.isfinite(e)]
    reasons: dict[str, int] = {}
    for c in cells:
        for st in c["per_stitch"]:
            if not st["success"]:
                reasons[str(st["reason"])] = reasons.get(str(st["reason"]), 0) + 1
    grasps = [str(st.get("grasp_source") or "") for c in cells for st in c["per_stitch"]]
    fallbacks: dict[str, int] = {}
    for g in grasps:
        if g != "vision":
            fallbacks[g or "not loaded"] = fallbacks.get(g or "not loaded", 0) + 1
    flagged = {
        str(c["seed"]): {a: chk for a, chk in c["registration_checks"].items() if not chk.get("ok", True)}
        for c in cells
    }
    return {
        "cells": len(cells),
        "task2": {
            "successes": k,
            "stitches": n,
            "success_rate": k / n if n else float("nan"),
            "wilson95": wilson_interval(k, n),
            "per_cell": {str(c["seed"]): f"{c['successes']}/{c['stitches']}" for c in cells},
            "failure_reasons": reasons,
            # The goal is with the grasp measured by vision: a stitch that fell back to the
            # design's grasp is counted here, with why, never silently.
            "grasps_by_vision": sum(g == "vision" for g in grasps),
            "grasp_fallbacks": fallbacks,
        },
        "task1": {
            "servo_mm_per_cell": {str(c["seed"]): c["task1_servo_mm"] for c in cells},
            "servo_mm_mean": float(np.mean(finite)) if finite else float("nan"),
            "servo_mm_t95": _t_interval(servo),
            "servo_mm_max": float(np.max(finite)) if finite else float("nan"),
            "servo_deg_mean": float(np.nanmean([c["task1_servo_deg"] for c in cells])),
            "open_loop_mm_mean": float(np.nanmean([c["task1_open_loop_mm"] for c in cells])),
            "servo_x2_mm_mean": float(np.nanmean([c["task1_servo_x2_mm"] for c in cells])),
            "cells_without_a_servo_figure": [c["seed"] for c in cells if not math.isfinite(c["task1_servo_mm"])],
        },
        # Per cell, the needle path's own smallest wall clearance (m), as learnt and as reproduced (held to the
        # design's placement, SewingConfig.hold_to_design): the margin each cell's needle error had to fit in.
        "needle_path_clearance_m": {
            which: {str(c["seed"]): min(c[key].values()) for c in cells if c.get(key)}
            for which, key in (("learnt", "learnt_clearance_m"), ("reproduced", "reference_clearance_m"))
        },
        "registrations_flagged": {s: f for s, f in flagged.items() if f},
        "start_postures_planned": [
            f"cell {c['seed']} stitch {st['index']} robot {r}: {how}"
            for c in cells
            for st in c["per_stitch"]
            for r, how in (st.get("start_postures") or {}).items()
            if how != "registered"
        ],
    }


def run_sweep(
    out_dir: str | Path,
    config: SweepConfig,
    *,
    command: str | None = None,
    on_cell: Callable[[dict], None] | None = None,
    on_stage: Callable[[str, int, int], None] | None = None,
    on_step: Callable[[str], None] | None = None,
) -> dict:
    """Run the main job on every cell of ``config`` under ``out_dir/cell_<seed>/`` and write
    ``cells.jsonl`` and ``sweep.json`` there; returns the sweep's document."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance(command)
    cells: list[dict] = []
    with (out / "cells.jsonl").open("w") as log:
        for seed in config.seeds:
            res = run_demo(
                out / f"cell_{seed}", config.for_cell(seed), command=prov["command"], on_stage=on_stage, on_step=on_step
            )
            line = _cell_line(seed, res.run_dir)
            cells.append(line)
            log.write(json.dumps(line, default=float) + "\n")
            log.flush()
            if on_cell is not None:
                on_cell(line)
    doc = {
        "schema": "visuoteach.sweep",
        "version": 1,
        **prov,
        "world": config.demo.setup.world.name,
        "seeds": list(config.seeds),
        "settings": {
            "stitches_per_cell": config.stitches,
            "constant_stitches_per_cell": config.constant_stitches,
            "setup": {**vars(config.demo.setup), "world": config.demo.setup.world.name},
            "trajectory": {k: v for k, v in vars(config.demo.trajectory).items() if k != "demo_seed"},
            "demonstrations": config.demo.demonstrations,
            "hold_to_design": config.demo.hold_to_design,
        },
        "summary": summarise_cells(cells),
        "per_cell": cells,
    }
    (out / "sweep.json").write_text(json.dumps(doc, indent=1, default=float))
    return doc
