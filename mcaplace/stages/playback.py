"""Playing a source frame by frame for `mcaplace live`: a recording (every channel, its frames decoded),
an image folder or a video (timed as `convert` times them), or a camera or stream; and the pace of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2

from mcaplace.errors import McaplaceError
from mcaplace.io import foxglove as fg
from mcaplace.io.images import encode_image
from mcaplace.io.sources import (CAMERA_TOPIC, FrameClock, camera_channel, content_start, folder_frames, image_names,
                                 source_kind, video_frames)
from mcaplace.options import ConvertOptions

MAX_CAMERA = 1023  # device numbers OpenCV opens (/dev/video0 ...); a larger number is a mistake, not a camera


def is_stream(source: str) -> bool:
    """A camera device number ("0") or a stream URL (rtsp://, http://, ...) that is not a file here."""
    return (source.isdigit() or "://" in source) and not Path(source).exists()


@dataclass
class Played:
    """One item of a source as it plays: a message of a recording (`copied`: schema, channel, message), a
    message made here for a frame of a folder, video or camera (`written`: topic, log time, message), and
    the decoded frame where it is one (`frame`, with `index` its place in the source's frames)."""

    log_time: int
    frame: object | None = None
    copied: tuple | None = None
    written: tuple | None = None


class Playback:
    """A source to play (`items()`, in log-time order): a recording (every channel, its frames decoded),
    an image folder or a video (frames timed as `convert` times them: --fps, the video's own times), or a
    camera or stream (frames as they come, at the wall clock's time; the latest is kept, the ones it
    replaced are counted in `dropped`). `traverse` is the recording's TraverseInfo (times, distances,
    positions), None for other sources; `total` the frames to come where known."""

    def __init__(self, source: str, topic: str | None = None, clock: str | None = None, gps_topic: str | None = None,
                 odometry_topic: str | None = None, fps: float | None = None):
        self.source, self.traverse, self.recording, self.total, self.dropped = source, None, None, None, 0
        self.image_topic = CAMERA_TOPIC
        self._camera = None
        if is_stream(source):
            self.kind, self.path = "camera", None
            self._camera = _Camera(source)
            return
        self.path = Path(source)
        self.kind = source_kind(self.path)
        if self.kind != "mcap" and (topic or clock or gps_topic or odometry_topic):
            raise McaplaceError(self.path, "--topic, --time, --gps-topic and --odometry-topic apply to recordings")
        if self.kind == "mcap":
            if fps is not None:
                raise McaplaceError(self.path, "--fps does not apply to a recording (it has its times)")
            from mcaplace.io.reader import open_recording
            from mcaplace.traverse import open_traverse

            self.traverse = open_traverse(self.path, topic, clock, gps_topic, odometry_topic)
            self.image_topic, self.total = self.traverse.image_topic, len(self.traverse.times)
            self.recording = open_recording(self.path)
        else:
            opts = ConvertOptions(fps=fps)
            self._clock = FrameClock(self.kind, opts, content_start(self.path, self.kind), self.path)
            self._frames = (folder_frames if self.kind == "folder" else video_frames)(self.path, opts, {"skipped": 0})
            if self.kind == "folder":
                self.total = len(image_names(self.path))

    def announce(self, sinks, skip=frozenset()) -> None:
        """Make the channels the source's items go on (but those of `skip`) before any item is sent: the
        camera channel of frames made here on every sink; a recording's channels on the server (a recording
        file copying them makes each as its first message comes)."""
        if self.recording is None:
            camera_channel(sinks)
        elif sinks.server is not None:
            for schema, channel in self.recording.channel_records():
                if channel.topic not in skip:
                    sinks.server.raw_channel(schema, channel)

    @property
    def live(self) -> bool:
        """A camera or stream: it goes at its own pace (no --rate), and has no end of its own."""
        return self._camera is not None

    def items(self, stop=None) -> Iterator[Played]:
        """The source's items in order; a camera's wait for its next frame ends when `stop` (an Event) is set."""
        from mcaplace.io.reader import Frame

        if self.recording is not None:
            for schema, channel, message, frame in self.recording.iter_playback(self.image_topic):
                if frame is not None:
                    frame.log_time = int(self.traverse.times[frame.index])  # by the traverse's clock
                yield Played(message.log_time, frame, copied=(schema, channel, message))
        elif self._camera is not None:
            for index, (t, image) in enumerate(self._camera.frames(stop)):
                data = encode_image(image, "jpeg", 90)
                yield Played(t, Frame(index, t, image, data, "jpeg"),
                             written=(CAMERA_TOPIC, t, fg.compressed_image(t, data, "jpeg")))
                self.dropped = self._camera.dropped
        else:
            for index, source_frame in enumerate(self._frames):
                t = self._clock.time_of(source_frame)  # decoded once, by the reader that checked it
                yield Played(t, Frame(index, t, source_frame.image, source_frame.data, source_frame.format),
                             written=(CAMERA_TOPIC, t, fg.compressed_image(t, source_frame.data, source_frame.format)))

    def close(self) -> None:
        if self.recording is not None:
            self.recording.close()
        if self._camera is not None:
            self._camera.close()

    def __enter__(self) -> "Playback":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Camera:
    """A camera device or stream read on a thread of its own, which keeps the latest frame only: a reader
    that falls behind skips frames (counted in `dropped`), and nothing queues."""

    def __init__(self, source: str):
        import threading

        self.source = source
        if source.isdigit() and int(source) > MAX_CAMERA:
            raise McaplaceError(source, f"is not a camera: camera numbers go from 0 to {MAX_CAMERA}")
        self.cap = cv2.VideoCapture(int(source) if source.isdigit() else source)
        if not self.cap.isOpened():
            self.cap.release()
            raise McaplaceError(source, "cannot open as a camera or stream")
        self.dropped, self.ended, self._latest = 0, False, None
        self._stop = threading.Event()
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, name="mcaplace-camera", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        import time

        while not self._stop.is_set():
            ok, image = self.cap.read()
            with self._new:
                if not ok:
                    self.ended = True
                    self._new.notify_all()
                    return
                if self._latest is not None:
                    self.dropped += 1
                self._latest = (time.time_ns(), image)
                self._new.notify_all()

    def frames(self, stop=None):
        while stop is None or not stop.is_set():
            with self._new:
                while self._latest is None and not self.ended and not (stop is not None and stop.is_set()):
                    self._new.wait(0.1)
                if self._latest is None:
                    return
                item, self._latest = self._latest, None
            yield item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.cap.release()


class Pace:
    """When each item is due: its log time after the first, over `rate` (None: at once)."""

    def __init__(self, rate, stop):
        self.rate = None if rate == "max" else float(rate)
        self.start_wall = self.start_log = None
        self.stop = stop

    def wait(self, log_time: int) -> float:
        """Sleep until the item is due (or the run is stopped); how late it is (s)."""
        if self.rate is None:
            return 0.0
        now = time.perf_counter()
        if self.start_wall is None:
            self.start_wall, self.start_log = now, log_time
        due = self.start_wall + (log_time - self.start_log) / 1e9 / self.rate
        if now < due:
            self.stop.wait(due - now)
            now = time.perf_counter()
        return now - due
