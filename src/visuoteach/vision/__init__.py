"""Vision: cameras and stereo rigs, marker tool bodies, frame sources, and the tool poses it emits."""

from visuoteach.vision.camera import CameraModel, StereoRig
from visuoteach.vision.frames import Frame, FrameSource, StereoFrame
from visuoteach.vision.records import PoseStatus, ToolPose
from visuoteach.vision.tools import Marker, PrismSpec, ToolBody, load_tools, save_tools

__all__ = [
    "CameraModel",
    "Frame",
    "FrameSource",
    "Marker",
    "PoseStatus",
    "PrismSpec",
    "StereoFrame",
    "StereoRig",
    "ToolBody",
    "ToolPose",
    "load_tools",
    "save_tools",
]

# Detection, tracking, pose and needle grasp (issue 4, branch vispose).
from visuoteach.vision.detect import MarkerDetector, MarkerObservation
from visuoteach.vision.fbtrack import CornerTracker
from visuoteach.vision.needle import NeedleGrasp, NeedleNotFoundError, detect_needle_grasp
from visuoteach.vision.pose import PoseSolution, ToolObservations, refine_pose, solve_tool_pose
from visuoteach.vision.refine import EccRefiner
from visuoteach.vision.tracker import Tracker, TrackerConfig

__all__ += [
    "CornerTracker",
    "EccRefiner",
    "MarkerDetector",
    "MarkerObservation",
    "NeedleGrasp",
    "NeedleNotFoundError",
    "PoseSolution",
    "ToolObservations",
    "Tracker",
    "TrackerConfig",
    "detect_needle_grasp",
    "refine_pose",
    "solve_tool_pose",
]

# Frame sources, the rig file and stream tracking (track_stereo behind `visuoteach track`).
from visuoteach.vision.rigfile import load_rig, save_rig  # noqa: E402
from visuoteach.vision.sources import open_stereo  # noqa: E402
from visuoteach.vision.track import ToolTrackStats, TrackSummary, track_stereo  # noqa: E402

__all__ += ["ToolTrackStats", "TrackSummary", "load_rig", "open_stereo", "save_rig", "track_stereo"]
