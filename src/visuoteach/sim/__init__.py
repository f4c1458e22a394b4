"""The simulated cell: the demonstrator (a simulated person sewing), the nominal stitch and the sewing check."""

from visuoteach.sim.demonstrator import (
    DemonstratorConfig,
    SimulatedDemonstration,
    demonstrate,
    presenting_mandrel_poses,
)
from visuoteach.sim.sewing_check import (
    REASONS,
    FailureReason,
    SewingTolerances,
    StitchResult,
    check_stitch,
    check_stitches,
    wall_distance,
)
from visuoteach.sim.stitch import StitchGeometry, solve_stitch_geometry

__all__ = [
    "REASONS",
    "DemonstratorConfig",
    "FailureReason",
    "SewingTolerances",
    "SimulatedDemonstration",
    "StitchGeometry",
    "StitchResult",
    "check_stitch",
    "check_stitches",
    "demonstrate",
    "presenting_mandrel_poses",
    "solve_stitch_geometry",
    "wall_distance",
]
