"""Which of a real cell's error sources the simulated cell has: the one switch of ``--world``.

Each source is a named, seeded, documented part of the simulator, off in the ideal world (the kind cell
the project was built in) and on in the realistic one; :meth:`World.only` turns one on alone, for the
error budget (what each source costs).

========  ==========================================================================================
source    what it is (where its magnitudes come from: each module's docstrings)
========  ==========================================================================================
camera    image formation measured on real webcam pairs: noise per grey level, optics blur, JPEG at
          quality 50, vignetting, an uneven lamp with glare on the printed faces, lens distortion,
          motion blur over the exposure (:meth:`~visuoteach.sim.camera.CameraConfig.realistic`,
          :mod:`visuoteach.sim.imaging`, :mod:`visuoteach.sim.motion_blur`)
timing    the cameras' timing: unsynchronised views (a fixed offset within half a frame), a latency drawn
          in 100-170 ms with jitter, frames stamped on arrival minus a configured 100 ms
          (:class:`~visuoteach.sim.timing.CameraTiming`); the set-up then estimates the latency from a
          tool turned by an arm (:mod:`visuoteach.control.latency`) and corrects the stamps
robots    a KUKA LBR under FRI position control: servo bandwidth, acceleration and jerk limits, a cycle's
          delay, gravity sag through joint compliance, quantised encoders, as-built DH errors drawn from
          a distribution rather than scaled to a target (:meth:`~visuoteach.sim.dynamics.RobotWorld.
          realistic`)
tools     the marker prisms as printed and glued: each face off the tool file by about 0.3 mm and
          0.5 deg (:mod:`visuoteach.sim.toolerrors`); the set-up then measures each tool's layout from
          48 stereo pairs of it turned by hand (:func:`~visuoteach.experiments.session.calibrate_tools`,
          ``visuoteach calibrate-tool``'s code) before the robots hold them
person    the simulated person's spread calibrated to the real demonstrations (dVRK, RoboTasks), who
          plans the stitch from the slots as seen and sometimes fails and redoes it
          (:meth:`~visuoteach.sim.demonstrator.DemonstratorConfig.realistic`)
========  ==========================================================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from visuoteach.errors import InvalidInputError

__all__ = ["SOURCES", "World"]

SOURCES = ("camera", "timing", "robots", "tools", "person")


@dataclass(frozen=True)
class World:
    """The simulated cell's error sources (see the module docstring); each True is on."""

    camera: bool = False
    timing: bool = False
    robots: bool = False
    tools: bool = False
    person: bool = False

    @classmethod
    def ideal(cls) -> World:
        """None of them: the kind cell (a reference row, never the figure a real cell would give)."""
        return cls()

    @classmethod
    def realistic(cls) -> World:
        """All of them."""
        return cls(**dict.fromkeys(SOURCES, True))

    @classmethod
    def only(cls, source: str) -> World:
        """One source alone (the error budget's rows)."""
        if source not in SOURCES:
            raise InvalidInputError(f"world: unknown source {source!r} (sources: {', '.join(SOURCES)})")
        return cls(**{source: True})

    @classmethod
    def parse(cls, text: str) -> World:
        """``"ideal"``, ``"realistic"``, or ``"ideal+camera+robots"`` (the ideal world with those sources)."""
        head, *extra = [t.strip() for t in text.split("+")]
        if head not in ("ideal", "realistic"):
            raise InvalidInputError(f"world {text!r}: expected ideal, realistic or ideal+SOURCE[+SOURCE...]")
        world = cls.realistic() if head == "realistic" else cls.ideal()
        for source in extra:
            if source not in SOURCES:
                raise InvalidInputError(f"world {text!r}: unknown source {source!r} (sources: {', '.join(SOURCES)})")
            world = dataclasses.replace(world, **{source: True})
        return world

    @property
    def name(self) -> str:
        """``"ideal"``, ``"realistic"`` or ``"ideal+..."``."""
        on = [s for s in SOURCES if getattr(self, s)]
        if len(on) == len(SOURCES):
            return "realistic"
        return "+".join(["ideal", *on])

    def camera_config(self, rate_hz: float = 30.0, noise_std: float = 2.0, seed: int = 0):
        """The cameras' settings: the webcam model, or the ideal camera with ``noise_std`` grey levels."""
        from visuoteach.sim.camera import CameraConfig
        from visuoteach.sim.timing import CameraTiming

        timing = CameraTiming(seed=seed) if self.timing else None
        if self.camera:
            return CameraConfig.realistic(seed=seed, rate_hz=rate_hz, timing=timing)
        return CameraConfig(rate_hz=rate_hz, noise_std=noise_std, seed=seed, timing=timing)

    def cell_spec(self, variant: str = "robots", seed: int = 0):
        """The sewing cell's spec with this world's arms and tools."""
        from visuoteach.sim.dynamics import RobotWorld
        from visuoteach.sim.layout import sewing_cell
        from visuoteach.sim.toolerrors import REALISTIC_TOOL_ERRORS

        spec = sewing_cell(variant, seed=seed, robots=RobotWorld.realistic() if self.robots else RobotWorld.ideal())
        return dataclasses.replace(spec, tool_errors=REALISTIC_TOOL_ERRORS if self.tools else None)

    def person_config(self):
        """The simulated person's settings."""
        from visuoteach.sim.demonstrator import DemonstratorConfig

        return DemonstratorConfig.realistic() if self.person else DemonstratorConfig()
