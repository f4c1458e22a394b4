"""Tool bodies: which ArUco markers a tool carries and where they sit, read from a tool file (YAML).

The same file drives the vision pipeline (3-D marker corners for pose estimation) and the simulated cell
(where to paint each marker), so the two can never disagree.

Frames
------
``tool``
    The tool's working frame (the needle driver's jaw, the mandrel's axis): what is tracked and learned.
``body``
    The marker carrier (a prism adapter) frame. For a prism: origin on the prism axis at mid-length, ``z``
    along the axis, face ``k``'s outward normal at angle ``2 pi k / n`` from ``x`` in the ``xy`` plane.
``marker``
    OpenCV's ArUco marker frame: origin at the marker centre, ``x`` right, ``y`` up, ``z`` out of the face.
    Its corners, in OpenCV's order (top-left, top-right, bottom-right, bottom-left), are
    ``(-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0)`` for a marker of side ``s``.
    On a prism face, marker ``x`` runs around the prism (counter-clockwise seen from ``+z``) and marker
    ``y`` along the prism axis (``+z``).

File format (version 1)
-----------------------
.. code-block:: yaml

    version: 1
    tools:
      driver_a:
        dictionary: DICT_4X4_50        # a cv2.aruco predefined dictionary
        prism:                         # a regular n-gon prism, one marker per face
          faces: 5
          marker_size_m: 0.010         # side of the black marker square
          quiet_zone_m: 0.001          # white border around each marker on its face
          ids: [0, 1, 2, 3, 4]         # marker id on face k
          corrections:                 # optional: face k's marker as built, in its nominal marker frame
            - {translation: [0, 0, 0], rotvec: [0, 0, 0]}   # (one per face; from visuoteach calibrate-tool)
        T_tool_body: {translation: [0, 0, -0.08], rotvec: [0, 0, 0]}
        frames:                        # named frames in the tool frame (optional)
          flange: {translation: [0, 0, -0.15], rotvec: [0, 0, 0]}
      other_tool:
        dictionary: DICT_4X4_50
        markers:                       # a general layout: any squares in the body frame
          - {id: 30, size_m: 0.02, T_body_marker: {translation: [0, 0, 0], quat_xyzw: [0, 0, 0, 1]}}
      grid:
        dictionary: tutorial_dict.yml  # a dictionary file, relative to this file (or absolute)
        gridboard: {size: [5, 7], marker_size_m: 0.04, separation_m: 0.01}   # cv2.aruco.GridBoard
      chboard:
        dictionary: DICT_6X6_250
        charuco: {size: [5, 7], square_m: 0.04, marker_size_m: 0.02}         # cv2.aruco.CharucoBoard

``dictionary`` is a ``cv2.aruco`` predefined name or the path of a custom dictionary file
(:mod:`visuoteach.vision.dictionary`: an OpenCV FileStorage file as ``Dictionary.readDictionary``
reads it); a relative path is from the tool file's folder, and :attr:`ToolBody.dictionary` holds it
absolute.

A board (``gridboard`` or ``charuco``: ``size`` is OpenCV's, markers for a GridBoard, squares for a
ChArUco board; optional ``ids``, one per marker in OpenCV's order, as the board's constructor takes
them; ``legacy: true`` for a ChArUco board of OpenCV's pre-4.6 pattern) is a tool whose markers are
OpenCV's board object's (``getIds``, ``getObjPoints``), its body frame the board frame of
:mod:`visuoteach.vision.boards` (origin at the board's first corner, ``z`` into the board), so a board
tool's ``T_cam_body`` is the pose ``cv2.solvePnP`` gives for the board. Only the markers are tracked
(a ChArUco board's chessboard corners are not). ``layout_scale`` (default 1) is the board as printed:
its markers' centres that factor further from the board's centre than OpenCV's board says
(:func:`visuoteach.vision.boards.measure_layout_scale` measures it on photos of a ChArUco board).

A pose is ``translation`` (m) with one of ``rotvec`` (rad) or ``quat_xyzw``; omitted parts are zero.

A prism's ``corrections`` say where each face's marker really is on a tool as made (printed, glued):
``T_nominal_marker``, the as-built marker frame in the nominal one of :func:`prism_markers`. They are what
``visuoteach calibrate-tool`` measures (:mod:`visuoteach.vision.toolcal`) and keep the tool one prism
(printable, renderable) rather than a list of loose markers; without them the prism is exactly nominal.
Extra keys under a tool (``design``, say, for a mandrel's slots) are kept in :attr:`ToolBody.extra`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.errors import DataNotFoundError, InvalidInputError, read_yaml
from visuoteach.geometry import se3
from visuoteach.vision.boards import CharucoSpec, GridboardSpec, MarkerBoardSpec, board_marker_poses
from visuoteach.vision.dictionary import canonical_spec, dictionary_size, spec_label

__all__ = [
    "FILE_VERSION",
    "Marker",
    "PrismSpec",
    "ToolBody",
    "default_tools_path",
    "load_tools",
    "marker_corners_local",
    "pose_from_yaml",
    "pose_to_yaml",
    "prism_markers",
    "save_tools",
    "tool_to_yaml",
]

FILE_VERSION = 1
_TOPIC_TOKEN = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
# Largest per-face correction a prism file may hold (m, rad): see _corrections_from_yaml.
_MAX_CORRECTION_M = 0.005
_MAX_CORRECTION_RAD = float(np.radians(15.0))


def marker_corners_local(size_m: float) -> NDArray[np.float64]:
    """Corners of a square marker of side ``size_m`` in its own frame, OpenCV order, shape (4, 3)."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class Marker:
    """One square ArUco marker on a tool.

    Attributes
    ----------
    id : int
        Marker id in the tool's dictionary.
    size_m : float
        Side of the black square (m).
    T_body_marker : ndarray, shape (4, 4)
        Pose of the marker frame in the body (carrier) frame.
    """

    id: int
    size_m: float
    T_body_marker: NDArray[np.float64]

    def corners_body(self) -> NDArray[np.float64]:
        """The four corners in the body frame (m), OpenCV order, shape (4, 3)."""
        return se3.transform_points(self.T_body_marker, marker_corners_local(self.size_m))


@dataclass(frozen=True)
class PrismSpec:
    """A regular n-gon prism adapter carrying one marker per face.

    Attributes
    ----------
    faces : int
    marker_size_m, quiet_zone_m : float
    ids : tuple of int
        Marker id on face ``k``.
    corrections : tuple of tuple of float
        Empty (the nominal prism), or per face ``(x, y, z, rx, ry, rz)`` (m, rad): the pose of the marker
        as built in its nominal marker frame, ``T_nominal_marker`` (:func:`visuoteach.geometry.se3.to_vec`
        form). Plain tuples, so the spec stays hashable and comparable.
    """

    faces: int
    marker_size_m: float = 0.010
    quiet_zone_m: float = 0.001
    ids: tuple[int, ...] = ()
    corrections: tuple[tuple[float, ...], ...] = ()

    def T_nominal_marker(self) -> NDArray[np.float64]:
        """The corrections as poses, shape (faces, 4, 4) (identities when there are none)."""
        if not self.corrections:
            return np.tile(np.eye(4), (self.faces, 1, 1))
        v = np.asarray(self.corrections, dtype=float)
        if v.shape != (self.faces, 6) or not np.isfinite(v).all():
            raise InvalidInputError(f"prism: corrections must be {self.faces} poses of 6 finite numbers")
        return se3.from_vec(v)

    @property
    def face_width_m(self) -> float:
        """Width of one face (the polygon's edge): marker plus quiet zone on both sides (m)."""
        return self.marker_size_m + 2.0 * self.quiet_zone_m

    @property
    def apothem_m(self) -> float:
        """Distance from the prism axis to the centre of a face (m)."""
        return self.face_width_m / (2.0 * np.tan(np.pi / self.faces))

    @property
    def length_m(self) -> float:
        """Length of the prism along its axis (m): a square face."""
        return self.face_width_m


def prism_markers(spec: PrismSpec) -> tuple[Marker, ...]:
    """The markers of a prism adapter, face ``k`` carrying ``spec.ids[k]``, in the body frame."""
    if spec.faces < 3:
        raise InvalidInputError(f"prism: need at least 3 faces, got {spec.faces}")
    if len(spec.ids) != spec.faces:
        raise InvalidInputError(f"prism: {spec.faces} faces need {spec.faces} ids, got {len(spec.ids)}")
    T_fix = spec.T_nominal_marker() if spec.corrections else None
    out = []
    for k, marker_id in enumerate(spec.ids):
        phi = 2.0 * np.pi * k / spec.faces
        normal = np.array([np.cos(phi), np.sin(phi), 0.0])
        x = np.array([-np.sin(phi), np.cos(phi), 0.0])
        y = np.array([0.0, 0.0, 1.0])
        T = se3.make(np.column_stack([x, y, normal]), spec.apothem_m * normal)
        if T_fix is not None:
            T = T @ T_fix[k]
        out.append(Marker(int(marker_id), spec.marker_size_m, T))
    return tuple(out)


@dataclass(frozen=True)
class ToolBody:
    """A tracked tool: its markers and where the marker body sits in the tool frame.

    Attributes
    ----------
    name : str
    dictionary : str
        A dictionary spec (:mod:`visuoteach.vision.dictionary`): a ``cv2.aruco`` predefined name, e.g.
        ``"DICT_4X4_50"``, or the absolute path of a dictionary file.
    markers : tuple of Marker
    T_tool_body : ndarray, shape (4, 4)
        Pose of the marker body frame in the tool frame.
    prism : PrismSpec or None
        The prism the markers were made from, if any (for printing templates and rendering).
    board : GridboardSpec or CharucoSpec or None
        The board the markers are, if any (its body frame is the board frame).
    frames : dict of str to ndarray (4, 4)
        Named frames in the tool frame (e.g. ``"flange"``).
    extra : dict
        Further keys of the tool's entry in the file, kept as read (e.g. a mandrel's ``design``).
    """

    name: str
    dictionary: str
    markers: tuple[Marker, ...]
    T_tool_body: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    prism: PrismSpec | None = None
    frames: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    board: MarkerBoardSpec | None = None

    @property
    def ids(self) -> NDArray[np.int64]:
        """Marker ids, shape (n_markers,)."""
        return np.array([m.id for m in self.markers], dtype=np.int64)

    def corners_tool(self) -> NDArray[np.float64]:
        """All marker corners in the tool frame (m), OpenCV order, shape (n_markers, 4, 3)."""
        body = np.stack([m.corners_body() for m in self.markers])
        return se3.transform_points(self.T_tool_body, body)

    def T_tool_marker(self) -> NDArray[np.float64]:
        """Pose of each marker frame in the tool frame, shape (n_markers, 4, 4)."""
        return self.T_tool_body @ np.stack([m.T_body_marker for m in self.markers])

    def marker_index(self, marker_id: int) -> int:
        """Position of the marker with this id in :attr:`markers`; ``KeyError`` if the tool has none."""
        for i, m in enumerate(self.markers):
            if m.id == marker_id:
                return i
        raise KeyError(f"tool {self.name!r} has no marker {marker_id}")


def pose_from_yaml(node: Any, where: str) -> NDArray[np.float64]:
    """A pose from ``{translation: [...], rotvec: [...] | quat_xyzw: [...]}``; errors name ``where``."""
    if node is None:
        return np.eye(4)
    if not isinstance(node, dict):
        raise InvalidInputError(f"{where}: a pose must be a mapping with translation and rotvec/quat_xyzw")
    unknown = set(node) - {"translation", "rotvec", "quat_xyzw"}
    if unknown:
        raise InvalidInputError(f"{where}: unknown pose keys {sorted(unknown)}")
    if "rotvec" in node and "quat_xyzw" in node:
        raise InvalidInputError(f"{where}: give rotvec or quat_xyzw, not both")
    try:
        t = np.asarray(node.get("translation", [0.0, 0.0, 0.0]), dtype=float)
        if "quat_xyzw" in node:
            q = np.asarray(node["quat_xyzw"], dtype=float)
            if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
                raise ValueError("quat_xyzw must be 4 finite numbers, not all zero")
            R = Rotation.from_quat(q).as_matrix()
        else:
            rv = np.asarray(node.get("rotvec", [0.0, 0.0, 0.0]), dtype=float)
            if rv.shape != (3,):
                raise ValueError("rotvec must be 3 numbers")
            R = Rotation.from_rotvec(rv).as_matrix()
        if t.shape != (3,):
            raise ValueError("translation must be 3 numbers")
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{where}: {exc}") from None
    return se3.as_pose(se3.make(R, t), where)


def pose_to_yaml(T: NDArray[np.float64]) -> dict[str, list[float]]:
    """The inverse of :func:`pose_from_yaml` (translation and rotation vector)."""
    v = se3.to_vec(T)
    return {"translation": [float(x) for x in v[:3]], "rotvec": [float(x) for x in v[3:]]}


def _positive(value: Any, where: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}: expected a number, got {value!r}") from None
    if not np.isfinite(x) or x <= 0:
        raise InvalidInputError(f"{where}: must be a positive number of metres, got {value!r}")
    return x


def _integer(value: Any, where: str, what: str) -> int:
    """``value`` as an int when it is one (an integral YAML number; not a bool, a string or 0.7)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not float(value).is_integer():
        raise InvalidInputError(f"{where}: {what} must be an integer, got {value!r}")
    return int(value)


def _marker_id(value: Any, where: str, dictionary: str, n_ids: int) -> int:
    i = _integer(value, where, "a marker id")
    if not 0 <= i < n_ids:
        raise InvalidInputError(f"{where}: marker id {i} is not in {spec_label(dictionary)} (ids 0 to {n_ids - 1})")
    return i


_BOARD_KEYS = {
    "gridboard": ({"size", "marker_size_m", "separation_m"}, {"ids", "layout_scale"}),
    "charuco": ({"size", "square_m", "marker_size_m"}, {"ids", "legacy", "layout_scale"}),
}


def _board_from_yaml(kind: str, node: Any, w: str, dictionary: str, n_ids: int) -> MarkerBoardSpec:
    """A ``gridboard`` or ``charuco`` entry of a tool (module docstring) as its board spec."""
    if not isinstance(node, dict):
        raise InvalidInputError(f"{w}.{kind}: must be a mapping")
    required, optional = _BOARD_KEYS[kind]
    missing = sorted(required - set(node))
    if missing:
        raise InvalidInputError(f"{w}.{kind}: missing field {missing[0]!r}")
    unknown = sorted(set(node) - required - optional)
    if unknown:
        raise InvalidInputError(f"{w}.{kind}: unknown field {unknown[0]!r} (it takes {sorted(required | optional)})")
    size = node["size"]
    if not isinstance(size, list) or len(size) != 2:
        raise InvalidInputError(f"{w}.{kind}.size: must be [columns, rows]")
    cols, rows = (_integer(v, f"{w}.{kind}.size", "a board size") for v in size)
    if cols < 1 or rows < 1 or cols * rows > 10_000:
        raise InvalidInputError(f"{w}.{kind}.size: {cols}x{rows} is not a board (1 to 10000 cells)")
    ids: tuple[int, ...] = ()
    if "ids" in node:
        if not isinstance(node["ids"], list):
            raise InvalidInputError(f"{w}.{kind}.ids: must be a list of marker ids, one per marker")
        ids = tuple(_marker_id(v, f"{w}.{kind}.ids[{k}]", dictionary, n_ids) for k, v in enumerate(node["ids"]))
    marker = _positive(node["marker_size_m"], f"{w}.{kind}.marker_size_m")
    scale = node.get("layout_scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float):
        raise InvalidInputError(f"{w}.{kind}.layout_scale: expected a number, got {scale!r}")
    try:
        if kind == "gridboard":
            sep = _quiet_zone(node["separation_m"], f"{w}.{kind}.separation_m")
            return GridboardSpec(cols, rows, marker, sep, dictionary, ids, float(scale))
        legacy = node.get("legacy", False)
        if not isinstance(legacy, bool):
            raise InvalidInputError(f"legacy must be true or false, got {legacy!r}")
        square = _positive(node["square_m"], f"{w}.{kind}.square_m")
        return CharucoSpec(cols, rows, square, marker, dictionary, legacy, ids, float(scale))
    except InvalidInputError as exc:
        raise InvalidInputError(f"{w}.{kind}: {exc}") from None


def _quiet_zone(value: Any, where: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}: expected a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0:
        raise InvalidInputError(f"{where}: must be a finite number of metres >= 0, got {value!r}")
    return x


def _corrections_from_yaml(node: Any, where: str) -> tuple[tuple[float, ...], ...]:
    """A prism's per-face corrections (a list of poses), as :attr:`PrismSpec.corrections`."""
    if node is None:
        return ()
    if not isinstance(node, list) or not node:
        raise InvalidInputError(f"{where}: must be a non-empty list of poses, one per face")
    out = []
    for k, c in enumerate(node):
        v = se3.to_vec(pose_from_yaml(c, f"{where}[{k}]"))
        # A correction of a made face is a fraction of a millimetre and a degree or so: one of centimetres
        # or tens of degrees is a different tool (or a mistake), not a correction.
        if np.linalg.norm(v[:3]) > _MAX_CORRECTION_M or np.linalg.norm(v[3:]) > _MAX_CORRECTION_RAD:
            raise InvalidInputError(
                f"{where}[{k}]: {np.linalg.norm(v[:3]) * 1e3:.2f} mm, {np.degrees(np.linalg.norm(v[3:])):.1f} deg "
                f"is beyond a correction (at most {_MAX_CORRECTION_M * 1e3:g} mm, "
                f"{np.degrees(_MAX_CORRECTION_RAD):g} deg)"
            )
        out.append(tuple(float(x) for x in v))
    return tuple(out)


_LAYOUTS = ("prism", "markers", "gridboard", "charuco")


def _tool_from_yaml(name: str, node: Any, where: str, base_dir: Path | None = None) -> ToolBody:
    if not isinstance(node, dict):
        raise InvalidInputError(f"{where}: tool {name!r} must be a mapping")
    w = f"{where}: tools.{name}"
    if not _TOPIC_TOKEN.fullmatch(name):
        raise InvalidInputError(f"{w}: a tool name is a ROS topic token (a letter, then letters, digits, '_')")
    dictionary = canonical_spec(node.get("dictionary"), base_dir=base_dir, where=f"{w}.dictionary")
    n_ids = dictionary_size(dictionary)
    layouts = [k for k in _LAYOUTS if k in node]
    if len(layouts) != 1:
        raise InvalidInputError(f"{w}: give exactly one of 'prism' or 'markers' (or a board: 'gridboard', 'charuco')")
    prism = None
    board = None
    if layouts[0] in _BOARD_KEYS:
        board = _board_from_yaml(layouts[0], node[layouts[0]], w, dictionary, n_ids)
        ids, sizes, T_board_marker = board_marker_poses(board)
        markers = tuple(Marker(int(i), float(s), T) for i, s, T in zip(ids, sizes, T_board_marker, strict=True))
    elif "prism" in node:
        p = node["prism"]
        if not isinstance(p, dict):
            raise InvalidInputError(f"{w}.prism: must be a mapping")
        missing = [k for k in ("faces", "ids") if k not in p]
        if missing:
            raise InvalidInputError(f"{w}.prism: missing field {missing[0]!r}")
        if not isinstance(p["ids"], list):
            raise InvalidInputError(f"{w}.prism.ids: must be a list of marker ids, one per face")
        prism = PrismSpec(
            faces=_integer(p["faces"], f"{w}.prism.faces", "the number of faces"),
            marker_size_m=_positive(p.get("marker_size_m", 0.010), f"{w}.prism.marker_size_m"),
            quiet_zone_m=_quiet_zone(p.get("quiet_zone_m", 0.001), f"{w}.prism.quiet_zone_m"),
            ids=tuple(_marker_id(v, f"{w}.prism.ids[{k}]", dictionary, n_ids) for k, v in enumerate(p["ids"])),
            corrections=_corrections_from_yaml(p.get("corrections"), f"{w}.prism.corrections"),
        )
        try:
            markers = prism_markers(prism)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{w}.{exc}") from None
    else:
        items = node["markers"]
        if not isinstance(items, list) or not items:
            raise InvalidInputError(f"{w}.markers: must be a non-empty list")
        markers = []
        for i, m in enumerate(items):
            mw = f"{w}.markers[{i}]"
            if not isinstance(m, dict) or "id" not in m or "size_m" not in m:
                raise InvalidInputError(f"{mw}: needs id and size_m")
            markers.append(
                Marker(
                    _marker_id(m["id"], f"{mw}.id", dictionary, n_ids),
                    _positive(m["size_m"], f"{mw}.size_m"),
                    pose_from_yaml(m.get("T_body_marker"), f"{mw}.T_body_marker"),
                )
            )
        markers = tuple(markers)
    ids = [m.id for m in markers]
    if len(set(ids)) != len(ids):
        raise InvalidInputError(f"{w}: marker ids repeat: {ids}")
    frames_node = node.get("frames") or {}
    if not isinstance(frames_node, dict):
        raise InvalidInputError(f"{w}.frames: must be a mapping of name to pose")
    frames = {str(k): pose_from_yaml(v, f"{w}.frames.{k}") for k, v in frames_node.items()}
    extra = {k: v for k, v in node.items() if k not in {"dictionary", *_LAYOUTS, "T_tool_body", "frames"}}
    return ToolBody(
        name=name,
        dictionary=dictionary,
        markers=markers,
        T_tool_body=pose_from_yaml(node.get("T_tool_body"), f"{w}.T_tool_body"),
        prism=prism,
        frames=frames,
        extra=extra,
        board=board,
    )


def load_tools(path: str | Path | None = None) -> dict[str, ToolBody]:
    """Read a tool file; the packaged sewing-cell tools when ``path`` is None.

    Raises
    ------
    DataNotFoundError
        If the file does not exist.
    InvalidInputError
        If it is not valid YAML or a field is missing or malformed; the message names the file and field.
    """
    path = Path(path) if path is not None else default_tools_path()
    if not path.is_file():
        raise DataNotFoundError(f"tool file {path} not found")
    doc = read_yaml(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("tools"), dict) or not doc["tools"]:
        raise InvalidInputError(f"{path}: expected a mapping with a non-empty 'tools' mapping")
    version = doc.get("version", FILE_VERSION)
    if isinstance(version, bool) or version != FILE_VERSION:
        raise InvalidInputError(f"{path}: field 'version' is {version!r} (this reads {FILE_VERSION})")
    tools = {str(k): _tool_from_yaml(str(k), v, str(path), path.parent) for k, v in doc["tools"].items()}
    seen: dict[tuple[str, int], str] = {}
    for t in tools.values():
        for i in t.ids:
            key = (t.dictionary, int(i))
            if key in seen:
                raise InvalidInputError(
                    f"{path}: marker {i} of {spec_label(t.dictionary)} is on both {seen[key]} and {t.name}"
                )
            seen[key] = t.name
    return tools


def save_tools(tools: dict[str, ToolBody], path: str | Path) -> None:
    """Write tools to a tool file that :func:`load_tools` reads back to the same bodies (a dictionary
    file is named relative to the tool file's folder)."""
    path = Path(path)
    out = {name: tool_to_yaml(t, base_dir=path.absolute().parent) for name, t in tools.items()}
    path.write_text(yaml.safe_dump({"version": FILE_VERSION, "tools": out}, sort_keys=False))


def tool_to_yaml(t: ToolBody, *, base_dir: str | Path | None = None) -> dict[str, Any]:
    """One tool's entry of a tool file (the inverse of what :func:`load_tools` reads for it); a dictionary
    file's path is written relative to ``base_dir`` when given."""
    dictionary = t.dictionary
    if base_dir is not None and not dictionary.startswith("DICT_"):
        dictionary = os.path.relpath(dictionary, base_dir)
    node: dict[str, Any] = {"dictionary": dictionary}
    if t.board is not None:
        b = t.board
        if isinstance(b, GridboardSpec):
            node["gridboard"] = {"size": [b.cols, b.rows], "marker_size_m": b.marker_m, "separation_m": b.separation_m}
        else:
            node["charuco"] = {"size": [b.cols, b.rows], "square_m": b.square_m, "marker_size_m": b.marker_m}
            if b.legacy:
                node["charuco"]["legacy"] = True
        entry = node["gridboard" if isinstance(b, GridboardSpec) else "charuco"]
        if b.ids:
            entry["ids"] = list(b.ids)
        if b.layout_scale != 1.0:
            entry["layout_scale"] = float(b.layout_scale)
    elif t.prism is not None:
        p = t.prism
        node["prism"] = {
            "faces": p.faces,
            "marker_size_m": p.marker_size_m,
            "quiet_zone_m": p.quiet_zone_m,
            "ids": list(p.ids),
        }
        if p.corrections:
            node["prism"]["corrections"] = [pose_to_yaml(T) for T in p.T_nominal_marker()]
    else:
        node["markers"] = [
            {"id": m.id, "size_m": m.size_m, "T_body_marker": pose_to_yaml(m.T_body_marker)} for m in t.markers
        ]
    node["T_tool_body"] = pose_to_yaml(t.T_tool_body)
    if t.frames:
        node["frames"] = {k: pose_to_yaml(v) for k, v in t.frames.items()}
    node.update(t.extra)
    return node


def default_tools_path() -> Path:
    """The packaged tool file of the sewing cell: needle drivers ``driver_a``, ``driver_b``, ``mandrel``."""
    path = Path(str(resources.files("visuoteach.vision") / "sewing_tools.yaml"))
    if not path.is_file():
        raise DataNotFoundError(f"packaged tool file {path} is missing: reinstall visuoteach")
    return path
