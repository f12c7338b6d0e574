"""The reference frames a match image shows, read once from the model's reference recording and kept
compressed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.io import open_recording
from mcaplace.io.digest import content_hash
from mcaplace.io.images import decode_image_bytes, encode_image
from mcaplace.outputs.channels import panel_image


class ReferenceFrames:
    """The reference frames the match image shows (`wanted`: every recognised place; None: every frame, for
    a live run), read once and kept compressed (as stored where that is small, else as a JPEG at the
    panel's height): memory is kilobytes a place."""

    def __init__(self, path: Path, expected_hash: str, image_topic: str | None, wanted: set[int] | None = None,
                 what: str = "the recording this model was trained on"):
        if content_hash(path) != expected_hash:
            raise McaplaceError(path, f"is not {what} (content hash differs)")
        self._bytes: dict[int, bytes] = {}
        with open_recording(path) as rec:
            for frame in rec.iter_frames(image_topic):
                if wanted is None or frame.index in wanted:
                    small = frame.data is not None and len(frame.data) <= 32 << 10
                    self._bytes[frame.index] = frame.data if small else encode_image(panel_image(frame.image), "jpeg", 90)

    @classmethod
    def of_model(cls, path: Path, model, wanted: set[int] | None = None) -> "ReferenceFrames":
        """The frames of a model's reference recording."""
        return cls(path, model.reference.content_hash, model.reference.image_topic, wanted)

    def encoded(self, index: int) -> tuple[bytes, str] | None:
        """A frame's stored bytes and their format (png or jpeg), or None."""
        data = self._bytes.get(index)
        return None if data is None else (data, "png" if data[:4] == b"\x89PNG" else "jpeg")

    def get(self, index: int) -> np.ndarray | None:
        data = self._bytes.get(index)
        return None if data is None else panel_image(decode_image_bytes(data))
