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
