"""Where frames come from: an image folder, a video or an MCAP recording (`source_kind`), read frame by
frame with their compressed bytes (`folder_frames`, `video_frames`, `mcap_frames`), and the time of each
(`FrameClock`: a timestamps table, --fps, or the source's own). `convert` writes them into a recording;
`live` plays them (mcaplace.stages.playback). What they are read with (`opts`) is any object with the
fields of the command line's ConvertOptions that a function reads (`every`, `skip_bad`, ...), so that
this layer knows no command line.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.io.content_time import exif_time, video_time
from mcaplace.io.images import ImageDecodeError, decode_image_bytes, encode_image, read_image_file, sniff_format
from mcaplace.io import foxglove as fg
from mcaplace.io.names import natural_key
from mcaplace.io.schemas import CompressedImage, FrameTransform, LocationFix, PoseInFrame
from mcaplace.tracks import (TIME_KEYS, haversine_path, parse_start_time, path_length, read_gps, read_odometry,
                             read_table, table_interpolator, yaw_to_quaternion)

logger = logging.getLogger(__name__)

CAMERA_TOPIC = "/camera/image/compressed"
IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm"}
VIDEO_EXTENSIONS = {".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".flv"}
DEFAULT_FPS = 1.0


@dataclass
class SourceFrame:
    index: int            # index in the source (file order, video frame number, message order)
    time: int | None      # ns, None where the source has no time
    data: bytes           # compressed bytes to store
    format: str           # "png" or "jpeg"
    name: str | None = None
    image: np.ndarray | None = None  # the decoded frame, where it was decoded on the way (live reuses it)


def source_kind(source: Path) -> str:
    if not source.exists():
        raise McaplaceError(source, "no such file or folder")
    if source.is_dir():
        # A ROS 2 bag folder (metadata.yaml and MCAP splits) is one recording; any other is images.
        has_bag = (source / "metadata.yaml").is_file() or (any(source.glob("*.mcap"))
                                                         and not any(p.suffix.lower() in IMAGE_EXTENSIONS
                                                                     for p in source.iterdir()))
        return "mcap" if has_bag else "folder"
    with open(source, "rb") as f:
        head = f.read(8)
    if head == b"\x89MCAP0\r\n":
        return "mcap"
    if source.suffix.lower() in VIDEO_EXTENSIONS or source.suffix.lower() not in IMAGE_EXTENSIONS | {".mcap"}:
        return "video"
    raise McaplaceError(source, "not an image folder, video or MCAP recording")


# -- sources --------------------------------------------------------------------------------------------
def image_names(folder: Path) -> list[str]:
    """The image files of a folder, in natural order (2.png before 10.png)."""
    return sorted((e.name for e in os.scandir(folder)
                   if os.path.splitext(e.name)[1].lower() in IMAGE_EXTENSIONS and e.is_file()), key=natural_key)


def folder_frames(folder: Path, opts, stats: dict) -> Iterator[SourceFrame]:
    # Names only (not Path objects): the listing is the one thing here that grows with the folder.
    names = image_names(folder)
    if not names:
        raise McaplaceError(folder, f"no images in folder (looked for {', '.join(sorted(IMAGE_EXTENSIONS))})")
    for index, name in enumerate(names):
        if index % opts.every:
            continue
        path = folder / name
        try:
            data = read_image_file(path)
            fmt = sniff_format(data)
            image = decode_image_bytes(data)  # every frame is checked: a corrupt file must not slip through
            if fmt is None:  # other formats are stored losslessly as PNG
                data, fmt = encode_image(image, "png"), "png"
        except (OSError, ImageDecodeError) as exc:
            if opts.skip_bad:
                stats["skipped"] += 1
                continue
            raise McaplaceError(path, f"unreadable image ({exc}); pass --skip-bad to skip such files") from None
        yield SourceFrame(index, None, data, fmt, path.name, image)


def video_frames(video: Path, opts, stats: dict) -> Iterator[SourceFrame]:
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise McaplaceError(video, "cannot open as a video")
    try:
        announced = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        fmt = "png" if opts.lossless else "jpeg"
        period_ns = 1e9 / (fps if fps > 0 else DEFAULT_FPS)
        index, last_ns = 0, -1
        while True:
            if index % opts.every:
                if not cap.grab():  # skipped frames are not decoded
                    break
                index += 1
                continue
            ok, image = cap.read()
            if not ok:
                break
            # Container times where they increase; else the nominal frame period.
            t_ns = int(round((cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0) * 1e6))
            if t_ns <= last_ns:
                t_ns = int(round(index * period_ns))
            last_ns = t_ns
            yield SourceFrame(index, t_ns, encode_image(image, fmt, opts.jpeg_quality), fmt, image=image)
            index += 1
        if index == 0:
            raise McaplaceError(video, "video has no frames (or cannot be decoded)")
        if announced > 0 and index < announced and opts.max_frames is None:
            if not opts.skip_bad:
                raise McaplaceError(video, f"video ends after {index} of {announced} frames (truncated?); "
                                           "pass --skip-bad to keep what was decoded")
            logger.warning("%s: video ends after %d of %d frames; kept what was decoded", video, index, announced)
    finally:
        cap.release()


def mcap_frames(recording, topic: str, opts, stats: dict) -> Iterator[SourceFrame]:
    for frame in recording.iter_frames(topic, skip_bad=opts.skip_bad, clock=opts.time or "log"):
        if frame.index % opts.every:
            continue
        data, fmt = frame.data, frame.format
        if data is None or fmt not in ("png", "jpeg"):
            data, fmt = encode_image(frame.image, "png"), "png"
        yield SourceFrame(frame.index, frame.log_time, data, fmt)
    stats["skipped"] += recording.skipped_frames


def content_start(source: Path, kind: str) -> tuple[int, str] | None:
    """When the source says it was recorded: a video's container time, the first photo's EXIF time."""
    if kind == "video":
        return video_time(source)
    if kind == "folder":
        names = image_names(source)
        for name in names[:1]:
            try:
                return exif_time(read_image_file(source / name), name)
            except (OSError, ImageDecodeError):
                return None
    return None


# -- times ----------------------------------------------------------------------------------------------
class FrameClock:
    """Assigns a log time to each source frame: from a timestamps CSV, from --fps, or from the source."""

    def __init__(self, kind: str, opts, content_start: tuple[int, str] | None = None,
                 path: Path | None = None):
        self.kind, self.last, self.path = kind, None, path  # path: the source, named in errors
        self.times: dict | None = None
        self.fps = opts.fps
        # Frame 0's time: --start-time, else the content's own (EXIF, the video's creation time), else 0.
        if opts.start_time:
            self.start, start_note = parse_start_time(opts.start_time), "--start-time"
        elif content_start is not None:
            self.start, start_note = content_start
        else:
            self.start, start_note = 0, "none in the source: 1970-01-01 (give --start-time)"
        if opts.timestamps is not None:
            if kind == "mcap":
                raise McaplaceError(opts.timestamps, "--timestamps does not apply to an MCAP input (it has its times)")
            self.table = read_table(opts.timestamps, {"time": TIME_KEYS}, ("time",), key_kinds=("frame", "file"),
                                    time_values=("time",))
            self.times = dict(zip(self.table.keys, self.table.columns["time"].tolist()))
        elif self.fps is not None and kind == "mcap":
            raise McaplaceError(None, "--fps does not apply to an MCAP input (it has its times)")
        elif self.fps is None and kind == "folder":
            self.fps = DEFAULT_FPS
            logger.info("no --fps or --timestamps given: assuming %g frame/s", DEFAULT_FPS)
        if self.times is not None:
            self.source = f"--timestamps {opts.timestamps.name}"
        elif kind == "mcap":
            self.source = "the input's header stamps" if opts.time == "header" else "the input's log times"
        else:
            rate = f"{self.fps:g} frame/s" if self.fps is not None else "the video's frame times"
            self.source = f"{rate}; start: {start_note}"

    def time_of(self, frame: SourceFrame) -> int:
        if self.times is not None:
            key = frame.name if self.table.key_kind == "file" else frame.index
            if key not in self.times:
                raise McaplaceError(self.table.path, f"no time for frame {frame.index} ({frame.name or 'no name'})")
            t = self.times[key]
        elif self.fps is not None:
            t = self.start + int(round(frame.index * 1e9 / self.fps))
        elif self.kind == "video":
            t = self.start + (frame.time or 0)
        else:
            t = frame.time
        if not 0 <= t < 2**63:
            raise McaplaceError(self.table.path if self.times is not None else self.path,
                                f"frame {frame.index} at {t} ns lies outside 1970 to 2262"
                                + (" (--fps or --start-time too large?)" if self.fps is not None else ""))
        if self.last is not None and t <= self.last:
            where = self.table.path if self.times is not None else self.path
            hint = {"mcap": " (every frame at one log time? try --time header, or --fps)",
                    "video": "", "folder": ""}.get(self.kind, "") if self.times is None else ""
            if self.fps is not None and t == self.last:
                hint = f" (--fps {self.fps:g} is too large to tell the frames apart)"
            raise McaplaceError(where, f"times go backwards: frame {frame.index} at {t} ns is not after the "
                                       f"previous frame at {self.last} ns{hint}")
        self.last = t
        return t


# -- odometry and GPS ------------------------------------------------------------------------------------
class Track:
    """Odometry or GPS rows, written at frame times (rows keyed by frame) or at their own times, and the
    distance travelled at every frame."""

    def __init__(self, kind: str, path: Path):
        self.kind = kind
        self.table = read_gps(path) if kind == "gps" else read_odometry(path)
        c = self.table.columns
        if kind == "gps":
            cumulative = haversine_path(c["latitude"], c["longitude"])
        else:
            xyz = np.stack([c["x"], c["y"], c.get("z", np.zeros_like(c["x"]))], axis=1)
            cumulative = path_length(xyz)
        self.distance_at = table_interpolator(self.table, cumulative)
        self.rows = {k: i for i, k in enumerate(self.table.keys)} if self.table.key_kind == "frame" else {}

    def register(self, out) -> None:
        if self.kind == "gps":
            out.protobuf_channel("/gps", LocationFix)
        else:
            out.protobuf_channel("/odom/pose", PoseInFrame)
            out.protobuf_channel("/tf", FrameTransform)

    def _write_row(self, out, row: int, t: int) -> None:
        c = self.table.columns
        if self.kind == "gps":
            alt = c["altitude"][row] if "altitude" in c and np.isfinite(c["altitude"][row]) else 0.0
            out.write("/gps", t, fg.location_fix(t, c["latitude"][row], c["longitude"][row], alt))
            return
        xyz = (c["x"][row], c["y"][row], c["z"][row] if "z" in c else 0.0)
        if "qw" in c:
            quat = (c["qx"][row], c["qy"][row], c["qz"][row], c["qw"][row])
        else:
            quat = tuple(yaw_to_quaternion(np.array([c["yaw"][row] if "yaw" in c else 0.0]))[0])
        out.write("/odom/pose", t, fg.pose_in_frame(t, xyz, quat))
        out.write("/tf", t, fg.frame_transform(t, xyz, quat))

    def write_frame(self, out, frame_index: int, t: int) -> None:
        if frame_index in self.rows:
            self._write_row(out, self.rows[frame_index], t)

    def write_timed(self, out, t_first: int, t_last: int) -> None:
        """Rows keyed by time, written at their own times (those within the recording)."""
        if self.table.key_kind != "time":
            return
        for row, t in enumerate(self.table.keys):
            if t_first <= t <= t_last:
                self._write_row(out, row, t)


def camera_channel(out) -> str:
    """Register the camera channel of frames made here (a folder's, a video's, a camera's) on `out`."""
    return out.protobuf_channel(CAMERA_TOPIC, CompressedImage)
