"""`mcaplace info`: what an MCAP file holds (any MCAP, not only mcaplace's)."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from mcaplace.errors import one_line
from mcaplace.io import open_recording
from mcaplace.io.names import MODEL_META, RECORDING_META


def main(path: str | Path) -> dict:
    with open_recording(path) as rec:
        channels = rec.channels()
        if any(c.message_count is None for c in channels):  # no statistics: count by reading
            counts: dict[str, int] = {}
            for _, ch, _ in rec.iter_messages():
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
            for c in channels:
                c.message_count = counts.get(c.topic, 0)
        span = rec.time_range()
        library, profile = rec.header()
        model = MODEL_META in rec.metadata()
        info = {
            "path": str(path), "size_bytes": rec.size, "library": library, "profile": profile,
            "indexed": rec.indexed, "damaged": rec.truncated,
            "start_time_ns": span[0] if span else None, "end_time_ns": span[1] if span else None,
            "duration_s": (span[1] - span[0]) / 1e9 if span else 0.0,
            "message_count": sum(c.message_count for c in channels),
            "channels": [{"id": c.id, "topic": c.topic, "schema": c.schema_name, "schema_encoding": c.schema_encoding,
                          "message_encoding": c.message_encoding, "message_count": c.message_count} for c in channels],
            "attachments": [{"name": a.name, "media_type": a.media_type, "size_bytes": len(a.data)}
                            for a in rec.attachments()],
            "metadata": rec.metadata(),
        }
    if model:  # a model: how its SVM arrays turned out, trivial SVMs included
        from mcaplace.outputs.modelfile import read_model
        info["svms"] = read_model(path).svm_summary()
    return info


def _time(ns: int | None) -> str:
    if ns is None:
        return "-"
    return dt.datetime.fromtimestamp(ns / 1e9, dt.timezone.utc).isoformat(timespec="milliseconds") + f" ({ns} ns)"


def format_text(info: dict) -> str:
    """The text `info` prints. Every name read from the file is shown escaped (a topic holding a newline or
    a terminal escape sequence must not clear the screen or forge a line), as --json does."""
    esc = one_line
    info = {**info, "path": esc(info["path"]),
            "channels": [{**c, **{k: esc(c[k] or "") for k in ("topic", "schema", "message_encoding")}}
                         for c in info["channels"]],
            "attachments": [{**a, "name": esc(a["name"]), "media_type": esc(a["media_type"])} for a in info["attachments"]],
            "metadata": {esc(k): v for k, v in info["metadata"].items()}}
    lines = [f"file:       {info['path']} ({info['size_bytes']} bytes, library {info['library']!r}"
             + (f", profile {info['profile']!r}" if info["profile"] else "") + ")"]
    if info["damaged"]:
        lines.append(f"damaged:    {info['damaged']}")
    times = info["metadata"].get(RECORDING_META, {}).get("time_source")
    lines += [f"start:      {_time(info['start_time_ns'])}", f"end:        {_time(info['end_time_ns'])}"]
    if times:
        lines.append(f"times from: {esc(times)}")
    lines += [f"duration:   {info['duration_s']:.3f} s", f"messages:   {info['message_count']}",
              f"channels:   {len(info['channels'])}"]
    width = max([len(c["topic"]) for c in info["channels"]] + [5])
    swidth = max([len(c["schema"]) for c in info["channels"]] + [6])
    for c in info["channels"]:
        lines.append(f"  {c['topic']:<{width}}  {c['schema'] or '(no schema)':<{swidth}}  "
                     f"{c['message_encoding']:<9} {c['message_count']:>8} msgs")
    lines.append(f"attachments: {len(info['attachments'])}")
    for a in info["attachments"]:
        lines.append(f"  {a['name']}  {a['media_type']}  {a['size_bytes']} bytes")
    if "svms" in info:
        lines.append("SVM arrays:")
        for row in info["svms"]:
            trivial = "unknown (model format 1)" if row["trivial"] is None else f"{row['trivial']} trivial"
            cv = ("fixed C and gamma (no cross-validation)" if row["mean_cv_accuracy"] < 0
                  else f"mean CV accuracy {row['mean_cv_accuracy']:.3f}")
            lines.append(f"  scale {row['segments']:>4}: {row['svms']} SVMs of {row.get('frames_per_segment', '?')} frames, "
                         f"{trivial} (saying nothing of their segment), {cv}, {row['support_vectors']} support vectors")
    lines.append(f"metadata:   {len(info['metadata'])}")
    for name, data in info["metadata"].items():
        lines.append(f"  {name}: {json.dumps(data, sort_keys=True)}")
    return "\n".join(lines)
