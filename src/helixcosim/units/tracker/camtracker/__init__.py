"""Camera tracker physics for the helical-microrobot co-simulation (numpy only).

Two orthogonal cameras, as in Venezian & Khalil's set-up: camera 1 sees the
x–y plane, camera 2 the y–z plane, 60 frames per second, sub-millimetre
accuracy.  Each camera takes frames at ``k / fps``, adds Gaussian noise,
quantises to pixels, drops frames and adds outliers at configured rates, and
delivers each frame after a latency (sample-and-hold).  The two views are fused
into a 3D position and a helix-axis direction.

This package never imports pythonfmu; the FMU slave script ``Tracker.py`` is a
thin wrapper around :class:`StereoTracker`.
"""
from __future__ import annotations

from .camera import REAL_FIELDS, TIME_TOLERANCE, Camera, CameraConfig, Frame
from .geometry import (CAM1_AXES, CAM2_AXES, axis_from_views, daxis_from_views, dhelix_axis,
                       helix_axis, project, projected_axis, quantise)
from .tracker import (CAMERA_FIELDS, INPUTS, LOCALS, OUTPUTS, PARAMETERS, TANGENT_INPUT_NAMES,
                      TANGENT_OUTPUT_NAMES, TANGENT_SEEDS, StereoTracker, check_parameters,
                      default_parameters, dfuse, fuse)

__all__ = [
    "REAL_FIELDS", "TIME_TOLERANCE", "Camera", "CameraConfig", "Frame",
    "CAM1_AXES", "CAM2_AXES", "axis_from_views", "daxis_from_views", "dhelix_axis", "helix_axis",
    "project", "projected_axis", "quantise",
    "CAMERA_FIELDS", "INPUTS", "LOCALS", "OUTPUTS", "PARAMETERS", "TANGENT_INPUT_NAMES",
    "TANGENT_OUTPUT_NAMES", "TANGENT_SEEDS", "StereoTracker", "check_parameters",
    "default_parameters", "dfuse", "fuse",
]
