"""Where images come from: a file, an OpenCV camera, or an Intel RealSense (optional extra).

Every source has `read() -> BGR uint8 image` and `close()`. `open_source("PATH" | "opencv:N" |
"realsense")` picks one from a string, as the command line takes it; `open_perceiver` binds one
source to each camera of a calibration file, in the file's order.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from gsc.perception.calibration import TagMap, load_cameras
from gsc.perception.reconstruct import PerceptionError, Perceiver

WARMUP_FRAMES = 5  # auto exposure settles over the first frames


class ImageFile:
    def __init__(self, path: str | Path):
        self.path = Path(path)

    def read(self) -> np.ndarray:
        if not self.path.is_file():
            raise PerceptionError(f"{self.path}: no such image file")
        image = cv2.imread(str(self.path), cv2.IMREAD_COLOR)
        if image is None:
            raise PerceptionError(f"{self.path}: not an image OpenCV can read")
        return image

    def close(self) -> None:
        pass


class OpenCVCamera:
    """A camera OpenCV can open (`cv2.VideoCapture(index)`), at the calibration's resolution."""

    def __init__(self, index: int = 0, width: int = 640, height: int = 480):
        self.index, self.width, self.height = index, width, height
        self._cap = None

    def _open(self):
        if self._cap is None:
            cap = cv2.VideoCapture(self.index)
            if not cap.isOpened():
                raise PerceptionError(f"cannot open camera {self.index} with OpenCV")
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            for _ in range(WARMUP_FRAMES):
                cap.read()
            self._cap = cap
        return self._cap

    def read(self) -> np.ndarray:
        ok, frame = self._open().read()
        if not ok or frame is None:
            raise PerceptionError(f"camera {self.index} returned no frame")
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class RealSenseCamera:
    """The colour stream of an Intel RealSense (needs `pip install pyrealsense2`)."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None):
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self._pipe = None

    def _open(self):
        if self._pipe is None:
            try:
                import pyrealsense2 as rs
            except ImportError:
                raise PerceptionError("RealSense cameras need the optional extra: pip install pyrealsense2") from None
            config = rs.config()
            if self.serial:
                config.enable_device(self.serial)
            config.enable_stream(rs.stream.color, self.width, self.height, rs.format.bgr8, self.fps)
            pipe = rs.pipeline()
            try:
                pipe.start(config)
            except RuntimeError as e:
                raise PerceptionError(f"cannot start the RealSense: {e}") from None
            for _ in range(WARMUP_FRAMES):
                pipe.wait_for_frames()
            self._pipe = pipe
        return self._pipe

    def read(self) -> np.ndarray:
        frames = self._open().wait_for_frames()
        color = frames.get_color_frame()
        if not color:
            raise PerceptionError("the RealSense returned no colour frame")
        return np.asanyarray(color.get_data()).copy()

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None


def open_source(spec: str, width: int = 640, height: int = 480):
    """'opencv:N' (camera N), 'realsense' or 'realsense:SERIAL', else an image file's path."""
    if spec.startswith("opencv:"):
        try:
            return OpenCVCamera(int(spec.split(":", 1)[1]), width, height)
        except ValueError:
            raise PerceptionError(f"{spec!r}: expected opencv:N with N the camera's index") from None
    if spec == "realsense" or spec.startswith("realsense:"):
        return RealSenseCamera(width, height, serial=spec.split(":", 1)[1] if ":" in spec else None)
    return ImageFile(spec)


def open_perceiver(specs: str | Sequence[str], calib: str | Path, tags: str | Path, *, keep_missing: bool = False) -> Perceiver:
    """A perceiver over the cameras of the calibration file `calib`, the i-th reading from `specs[i]` (one
    string: the one camera's source)."""
    specs = (specs,) if isinstance(specs, str) else tuple(specs)
    cameras = load_cameras(calib)
    if len(specs) != len(cameras):
        names = ", ".join(c.name for c in cameras)
        raise PerceptionError(f"{len(specs)} image source(s) for the {len(cameras)} camera(s) of {calib} ({names}): "
                              "give one source per camera, in the file's order")
    return Perceiver([(open_source(spec, c.width, c.height), c) for spec, c in zip(specs, cameras)], TagMap.load(tags),
                     keep_missing=keep_missing)
