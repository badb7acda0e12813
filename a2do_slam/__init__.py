"""a2do-slam: hybrid LiDAR-visual-inertial SLAM with a learned A2DO odometry frontend.

This package holds the shared vocabulary (types, geometry, config), the data (readers and the
simulator), the composition (SLAM step, runner) and the edges (recording, evaluation, CLI).
Importing it loads nothing heavy: torch lives in `frontend`, gtsam and kiss-icp in `backend`.
"""

__version__ = "0.1.0"
