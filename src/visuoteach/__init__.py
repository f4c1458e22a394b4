"""visuoteach: teach a cell of robots a cooperative manipulation task by showing it.

Hand-held tools carry ArUco markers, a calibrated stereo camera tracks them, a statistical model
(DTW-aligned demonstrations, GMM with cross-validated size, GMR) learns each motion primitive, and the
robots reproduce the task under position-based visual servoing with a latency-compensating dual-rate
Kalman filter (Huang et al., IROS 2017, arXiv 1706.00508).

Units are SI throughout (metres, radians, seconds); a transform ``T_a_b`` is the pose of frame ``b``
expressed in frame ``a``, a 4x4 homogeneous matrix, and ``T_a_c = T_a_b @ T_b_c``.
"""

__version__ = "0.1.0"

from visuoteach.errors import VisuoteachError

__all__ = ["VisuoteachError", "__version__"]
