"""The nominal stitch's geometry, by the design alone: :mod:`visuoteach.vision.stitch_geometry` (re-exported
here for the simulated person and its callers)."""

from visuoteach.vision.stitch_geometry import (
    DEFAULT_TILT_RAD,
    StitchGeometry,
    plan_visible_stitch,
    solve_stitch_geometry,
)

__all__ = ["DEFAULT_TILT_RAD", "StitchGeometry", "plan_visible_stitch", "solve_stitch_geometry"]
