"""The match streams of one query against one model, made in one place: what `match` (smoothed or
`--online`) and `live` write for the route, each frame and the end, to any sink that has the channel
methods of mcaplace.io.RecordingWriter (a file, the live server, both through a Tee). The shape is
foxglove-sdk's: a stream is made once and every sink receives it, so that the commands cannot drift apart.

A stream gives items (topic, log time, message): `match` merges them with the query's own messages in
log-time order, `live` publishes them as each frame is recognised.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from mcaplace.outputs.channels import NO_COHERENT_MATCH, NOT_ON_ROUTE, MatchChannels
from mcaplace.io.names import MATCH_META
from mcaplace.outputs.scores import attach_scores, match_metadata, score_arrays
from mcaplace.outputs.reference_frames import ReferenceFrames
from mcaplace.traverse import TraverseInfo
from mcaplace.recognition.results import place_match


class Sink(Protocol):
    """Where a stream's channels are registered (a RecordingWriter, a LiveServer, a Tee of them)."""

    def protobuf_channel(self, topic: str, cls, metadata: dict | None = None): ...

    def json_channel(self, topic: str, schema_name: str, metadata: dict | None = None): ...


class MatchStream:
    """The match streams of `model` (read from `model_path`) for a query `traverse` (None: a live source
    without one), with the side-by-side image where `refs` (the reference's frames) is given."""

    def __init__(self, model, model_path: Path, traverse: TraverseInfo | None, refs: ReferenceFrames | None = None,
                 scores: bool = False):
        self.model, self.model_path, self.traverse, self.refs, self.scores = model, model_path, traverse, refs, scores
        self.kind = model.reference.position_kind if model.reference_positions is not None else None
        self.lines_on_map = (self.kind == "gps" and traverse is not None and traverse.position_kind == "gps"
                             and traverse.positions is not None)
        # Words for a frame without a place: the paper's where its verification decides, else the filters'.
        self.none = NO_COHERENT_MATCH if model.by_sign else NOT_ON_ROUTE
        self.channels: MatchChannels | None = None
        self.answered = 0

    def register(self, sink: Sink, image_size: tuple[int, int] | None) -> None:
        """The channels, on `sink` (the query's image size sizes the borders: None until it is known, then
        `channels.image_size`)."""
        self.channels = MatchChannels(sink, image_size, self.kind, self.lines_on_map,
                                      self.model.reference.position_frame or "odom", scores=self.scores,
                                      match_image=self.refs is not None)

    def size(self, image_size: tuple[int, int]) -> None:
        """The query's image size, once known (it sizes the borders)."""
        self.channels.image_size = image_size

    def route(self, t: int) -> list[tuple]:
        """The reference route, once (where the reference has GPS)."""
        if self.kind != "gps":
            return []
        return [MatchChannels.route(t, self.model.reference_positions, self.model.reference.name)]

    @staticmethod
    def log(t: int, text: str) -> tuple:
        return MatchChannels.log(t, text)

    def frame(self, i: int, t: int, result, query_image=None) -> list[tuple]:
        """The items of query frame `i` at log time `t` from its recognition (mcaplace.recognition.results:
        a FrameMatch), with the query's image for the side-by-side one."""
        msg = place_match(self.model, result)
        place = msg["place_frame"]
        self.answered += place >= 0
        return self.channels.frame(t, msg, len(self.model.scales),
                                   query_fix=self.traverse.positions[i] if self.lines_on_map else None,
                                   query_image=query_image if self.refs is not None else None,
                                   reference_image=self.refs.get(place) if self.refs is not None and place >= 0 else None)

    def summary(self, query, frames: int, answered: int, **extra) -> dict:
        """What the run says of itself (the matches file's metadata, the command's result)."""
        return {"query": str(query), "model": str(self.model_path), "frames": frames, "answered": answered,
                "no_coherent_match": frames - answered, "scales": self.model.scales,
                "config": self.model.training.config, **extra}

    def finish(self, out, traverse: TraverseInfo, result, summary: dict, recording=None) -> None:
        """The end of a matches file: `scores.npz` of `result` (None: no frame was recognised), the query
        recording's attachments and metadata (its own matches' metadata left out), and the run's metadata."""
        if result is not None:
            attach_scores(out, score_arrays(self.model, traverse, result))
        if recording is not None:
            out.copy_records(recording, skip_metadata={MATCH_META})
        out.add_metadata(MATCH_META, match_metadata(self.model, traverse, summary))
