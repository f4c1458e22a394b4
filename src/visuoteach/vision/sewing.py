"""The sewing task's objects: the curved needle and the mandrel's slot design.

Both are read from the tool file (:mod:`visuoteach.vision.tools`), so the simulated cell, the vision
pipeline (needle grasp detection, slot poses from the detected mandrel) and the sewing check share one
description.

Frames
------
``needle``
    Origin at the centre of the needle's circle, the arc in the ``xy`` plane, ``z`` its axis. A point at
    arc angle ``theta`` is ``r (cos theta, sin theta, 0)``; the tail (swage) is at ``theta = 0``, the tip
    at ``theta = arc_rad`` (a half circle: ``(-r, 0, 0)``). Driving the needle forward turns it about
    ``+z``.
``mandrel``
    The mandrel tool frame: origin on the cylinder axis at mid-length, ``z`` along the axis.
``slot``
    Origin at the slot's centre on the outer surface, ``z`` the outward normal, ``x`` along the slot's
    long side, ``y = z x x``.
``stitch``
    One per slot pair: origin on the outer surface midway (in angle) between the entry and exit slots,
    ``z`` the outward normal there, ``x`` the surface tangent pointing from the entry slot to the exit
    slot, ``y = z x x``. A stitch learned in this frame serves every slot pair.

File format: under the mandrel tool (``tools.mandrel.design``) and a top-level ``objects.needle``:

.. code-block:: yaml

    objects:
      needle: {radius_m: 0.004, arc_rad: 3.14159, wire_radius_m: 0.00025, grasp_angle_rad: 0.3}
    tools:
      mandrel:
        ...
        design:
          outer_radius_m: 0.012
          wall_m: 0.001
          length_m: 0.060
          pair_direction: axial    # entry and exit slots one behind the other along the axis
          slot_length_m: 0.006     # across the stitch (around the circumference, for axial pairs)
          slot_width_m: 0.003      # along the stitch
          pair_spacing_m: 0.006    # entry to exit slot centre, along the surface
          rings_z_m: [-0.015, 0.0, 0.015]
          pairs_per_ring: 8

Axial pairs (the packaged design) put the needle's plane through the mandrel's axis, so the drivers,
whose shafts lie along the needle's axis, reach the stitch from either side of the mandrel (driver A from
one side with :meth:`NeedleSpec.T_tool_needle`, driver B from the other with its ``flipped`` grasp) and
never cross; ``circumferential`` pairs put it in the mandrel's cross-section, where both shafts run along
the mandrel from its free end.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.tools import default_tools_path, load_tools

__all__ = ["MandrelDesign", "NeedleSpec", "Slot", "load_sewing_objects"]


@dataclass(frozen=True)
class NeedleSpec:
    """A curved suture needle: an arc of a circle.

    Attributes
    ----------
    radius_m : float
        Radius of the needle's circle (m); the paper's needle is 8 mm across, 4 mm radius.
    arc_rad : float
        Angle the needle spans (rad); pi for a half circle.
    wire_radius_m : float
        Radius of the needle's wire (m).
    grasp_angle_rad : float
        Nominal arc angle at which a driver's jaws hold it (rad, from the tail).
    """

    radius_m: float = 0.004
    arc_rad: float = float(np.pi)
    wire_radius_m: float = 0.00025
    grasp_angle_rad: float = 0.3

    def points(self, n: int = 64, theta: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Points on the arc in the needle frame (m), from tail to tip, shape (n, 3)."""
        th = np.linspace(0.0, self.arc_rad, n) if theta is None else np.asarray(theta, dtype=float)
        return self.radius_m * np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=-1)

    @property
    def tip(self) -> NDArray[np.float64]:
        """The tip in the needle frame (m), shape (3,)."""
        return self.points(theta=np.array([self.arc_rad]))[0]

    @property
    def tip_direction(self) -> NDArray[np.float64]:
        """Unit direction the tip moves in when the needle is driven forward, needle frame, shape (3,)."""
        return np.array([-np.sin(self.arc_rad), np.cos(self.arc_rad), 0.0])

    def T_tool_needle(self, grasp_angle_rad: float | None = None, flipped: bool = False) -> NDArray[np.float64]:
        """The needle's pose in a driver's tool frame when the jaws (tool origin) hold it at an arc angle.

        The needle plane is perpendicular to the driver's shaft (needle ``z`` = tool ``z``) and the wire
        crosses the jaws along tool ``y``: the needle frame is the tool frame turned about ``z`` so that
        the grasp point lies on the tool origin with the arc's tangent along tool ``y``. ``flipped``: held
        from the other side of its plane (needle ``z`` = tool ``-z``, the needle turned by pi about the
        jaws' ``x``), as the second driver of a handover holds it, its shaft opposite the first's.
        """
        th = self.grasp_angle_rad if grasp_angle_rad is None else grasp_angle_rad
        # Rotate about z by -th: the grasp point r(cos th, sin th) goes to (r, 0), tangent to +y.
        c, s = np.cos(-th), np.sin(-th)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if flipped:
            R = np.diag([1.0, -1.0, -1.0]) @ R
        return se3.make(R, [-self.radius_m, 0.0, 0.0])


@dataclass(frozen=True)
class Slot:
    """A rectangular through-slot in the mandrel wall."""

    id: int
    T_mandrel_slot: NDArray[np.float64]
    length_m: float
    width_m: float

    def contains(self, points_slot: NDArray[np.float64], margin_m: float = 0.0) -> NDArray[np.bool_]:
        """Whether points given in the slot frame, shape (n, 3), fall inside the slot's rectangle (x, y)."""
        p = np.asarray(points_slot, dtype=float)
        return (np.abs(p[..., 0]) <= self.length_m / 2 - margin_m) & (np.abs(p[..., 1]) <= self.width_m / 2 - margin_m)


@dataclass(frozen=True)
class MandrelDesign:
    """A hollow cylinder with pairs of sewing slots.

    Attributes
    ----------
    outer_radius_m, wall_m, length_m : float
        Cylinder dimensions (m).
    slots : tuple of Slot
    pairs : tuple of (int, int)
        ``(entry slot id, exit slot id)`` of each stitch, in sewing order.
    """

    outer_radius_m: float
    wall_m: float
    length_m: float
    slots: tuple[Slot, ...]
    pairs: tuple[tuple[int, int], ...]

    @classmethod
    def regular(
        cls,
        outer_radius_m: float = 0.012,
        wall_m: float = 0.001,
        length_m: float = 0.060,
        slot_length_m: float = 0.010,
        slot_width_m: float = 0.002,
        pair_spacing_m: float = 0.005,
        rings_z_m: tuple[float, ...] = (-0.015, 0.0, 0.015),
        pairs_per_ring: int = 8,
        pair_direction: str = "circumferential",
    ) -> MandrelDesign:
        """Rings of slot pairs: in each ring, ``pairs_per_ring`` pairs evenly around the axis.

        ``pair_direction="circumferential"``: each pair two axial slots ``pair_spacing_m`` apart around
        the surface (entry first, counter-clockwise). ``"axial"``: two slots across the axis (their long
        side around the circumference), one behind the other along it, ``pair_spacing_m`` apart, the entry
        at the larger ``z`` (the stitch runs towards ``-z``).
        """
        if min(outer_radius_m, wall_m, length_m, slot_length_m, slot_width_m, pair_spacing_m) <= 0:
            raise InvalidInputError("mandrel design: dimensions must be positive")
        if wall_m >= outer_radius_m:
            raise InvalidInputError("mandrel design: the wall must be thinner than the radius")
        if pair_direction not in ("circumferential", "axial"):
            raise InvalidInputError(
                f"mandrel design: pair_direction must be circumferential or axial, got {pair_direction!r}"
            )
        axial = pair_direction == "axial"
        half = pair_spacing_m / (2.0 * outer_radius_m)
        if pair_spacing_m <= slot_width_m:
            raise InvalidInputError("mandrel design: slot pairs overlap")
        if axial:
            # Neighbouring pairs of a ring must not touch: the slots' chord against the pitch.
            if 2 * np.arcsin(min(1.0, slot_length_m / (2 * outer_radius_m))) >= 2 * np.pi / pairs_per_ring:
                raise InvalidInputError("mandrel design: slot pairs overlap")
        elif 2 * half * pairs_per_ring >= 2 * np.pi:
            raise InvalidInputError("mandrel design: slot pairs overlap")
        reach = pair_spacing_m / 2 + slot_width_m / 2 if axial else slot_length_m / 2
        slots, pairs = [], []
        for z in rings_z_m:
            if abs(z) + reach > length_m / 2:
                raise InvalidInputError(f"mandrel design: ring at z={z} m does not fit the mandrel length")
            for k in range(pairs_per_ring):
                phi = 2.0 * np.pi * k / pairs_per_ring
                ids = []
                if axial:
                    normal = np.array([np.cos(phi), np.sin(phi), 0.0])
                    x = np.array([-np.sin(phi), np.cos(phi), 0.0])  # the slot's long side: around the axis
                    places = [(normal, x, z + pair_spacing_m / 2), (normal, x, z - pair_spacing_m / 2)]
                else:
                    places = [
                        (np.array([np.cos(a), np.sin(a), 0.0]), np.array([0.0, 0.0, 1.0]), z)
                        for a in (phi - half, phi + half)
                    ]
                for normal, x, zs in places:
                    T = se3.make(
                        np.column_stack([x, np.cross(normal, x), normal]), outer_radius_m * normal + [0, 0, zs]
                    )
                    ids.append(len(slots))
                    slots.append(Slot(len(slots), T, slot_length_m, slot_width_m))
                pairs.append((ids[0], ids[1]))
        return cls(outer_radius_m, wall_m, length_m, tuple(slots), tuple(pairs))

    @classmethod
    def from_yaml(cls, node: dict[str, Any], where: str = "design") -> MandrelDesign:
        """The regular design from a ``design`` mapping of the tool file (keys as :meth:`regular`'s)."""
        if not isinstance(node, dict):
            raise InvalidInputError(f"{where}: must be a mapping")
        allowed = set(cls.regular.__code__.co_varnames[1 : cls.regular.__code__.co_argcount])
        unknown = set(node) - allowed
        if unknown:
            raise InvalidInputError(f"{where}: unknown keys {sorted(unknown)}")
        conv = {"rings_z_m": lambda v: tuple(float(z) for z in v), "pairs_per_ring": int, "pair_direction": str}
        try:
            kwargs = {k: conv.get(k, float)(v) for k, v in node.items()}
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{where}: {exc}") from None
        try:
            return cls.regular(**kwargs)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: {exc}") from None

    def slot(self, slot_id: int) -> Slot:
        """The slot with this id."""
        return self.slots[slot_id]

    def T_mandrel_stitch(self, pair_index: int) -> NDArray[np.float64]:
        """The stitch frame of slot pair ``pair_index`` (see the module docstring), shape (4, 4)."""
        entry, exit_ = (self.slots[i].T_mandrel_slot for i in self.pairs[pair_index % len(self.pairs)])
        n_in, n_out = entry[:3, 2], exit_[:3, 2]
        normal = n_in + n_out
        normal /= np.linalg.norm(normal)
        z_mid = 0.5 * (entry[2, 3] + exit_[2, 3])
        origin = self.outer_radius_m * normal + [0.0, 0.0, z_mid]
        x = exit_[:3, 3] - entry[:3, 3]
        x -= (x @ normal) * normal
        x /= np.linalg.norm(x)
        return se3.make(np.column_stack([x, np.cross(normal, x), normal]), origin)


def load_sewing_objects(path: str | Path | None = None) -> tuple[MandrelDesign, NeedleSpec]:
    """The mandrel design and needle of a tool file (the packaged sewing tools when ``path`` is None).

    Raises
    ------
    InvalidInputError
        If the file has no ``tools.mandrel.design`` or a malformed ``objects.needle``.
    """
    path = Path(path) if path is not None else default_tools_path()
    tools = load_tools(path)
    if "mandrel" not in tools or "design" not in tools["mandrel"].extra:
        raise InvalidInputError(f"{path}: no tools.mandrel.design")
    design = MandrelDesign.from_yaml(tools["mandrel"].extra["design"], f"{path}: tools.mandrel.design")
    doc = yaml.safe_load(path.read_text())
    node = (doc.get("objects") or {}).get("needle") or {}
    if not isinstance(node, dict):
        raise InvalidInputError(f"{path}: objects.needle must be a mapping")
    try:
        needle = NeedleSpec(**{k: float(v) for k, v in node.items()})
    except TypeError as exc:
        raise InvalidInputError(f"{path}: objects.needle: {exc}") from None
    if needle.radius_m <= 0 or not 0 < needle.arc_rad < 2 * np.pi:
        raise InvalidInputError(f"{path}: objects.needle: radius_m must be > 0 and arc_rad in (0, 2 pi)")
    return design, needle
