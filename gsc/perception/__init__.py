"""Real to sim: AprilTags seen by a calibrated camera -> a `Scene` (see reconstruct.py).

Names are imported on first use, so reading a calibration file does not load OpenCV.
"""

from importlib import import_module

_WHERE = {
    "CalibrationError": "calibration", "CameraCalibration": "calibration", "TagMap": "calibration",
    "TagSpec": "calibration", "load_cameras": "calibration", "look_at": "calibration",
    "MissingObjects": "reconstruct", "Observation": "reconstruct", "PerceptionError": "reconstruct", "Perceiver": "reconstruct",
    "Sighting": "reconstruct", "observe": "reconstruct", "observe_views": "reconstruct", "perceive": "reconstruct",
    "open_source": "sources",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'gsc.perception' has no attribute {name!r}")
    return getattr(import_module(f"gsc.perception.{_WHERE[name]}"), name)
