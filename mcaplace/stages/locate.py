"""`mcaplace locate`: where a few images were taken, by a model: the recognised place (reference frame,
its time and position) and the confidence of each image, or of each frame of a short sequence (a folder).

Images are matched one query per file; a folder's images, in natural name order, form one sequence (the
place filter then has the ones before each to go on), recognised online, as a robot driving would: each
image's place from that image and the ones before it. An image of a place the route never saw gets "not on
this route". Nothing is written.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import numpy as np

from mcaplace.api import PlaceRecognizer
from mcaplace.errors import McaplaceError
from mcaplace.io.images import ImageDecodeError, decode_image_bytes, read_image_file
from mcaplace.recognition.online import unsupported
from mcaplace.io.names import natural_key
from mcaplace.io.sources import IMAGE_EXTENSIONS


def _images(path: Path) -> list[tuple[str, np.ndarray]]:
    if path.is_dir():
        names = sorted((e.name for e in os.scandir(path) if os.path.splitext(e.name)[1].lower() in IMAGE_EXTENSIONS),
                       key=natural_key)
        if not names:
            raise McaplaceError(path, "no images in folder")
        files = [path / n for n in names]
    elif path.is_file():
        files = [path]
    else:
        raise McaplaceError(path, "no such file or folder")
    out = []
    for f in files:
        try:
            out.append((str(f), decode_image_bytes(read_image_file(f))))
        except (OSError, ImageDecodeError) as exc:
            raise McaplaceError(f, f"unreadable image ({exc})") from None
    return out


def main(model_path: str | os.PathLike, inputs: list[str | os.PathLike]) -> list[dict]:
    recognizer = PlaceRecognizer.load(model_path)
    model = recognizer.model
    if model.conf.given is not None:
        raise McaplaceError(model_path, f"was trained on {model.conf.given.name} descriptors made elsewhere: "
                                        "it cannot describe images (use match with --descriptors or --descriptor-topic)")
    rows = []
    for source in map(Path, inputs):
        frames = _images(source)
        places = recognizer.match([image for _, image in frames], online=unsupported(model) is None)
        for k, (name, _) in enumerate(frames):
            place = int(places.frame[k])
            row = {"image": name, "place_frame": place, "confidence": round(float(places.confidence[k]), 6),
                   "time_ns": int(places.time_ns[k])}
            if places.not_on_route is not None:
                row["not_on_route"] = round(float(places.not_on_route[k]), 6)
            row["time"] = (dt.datetime.fromtimestamp(row["time_ns"] / 1e9, dt.timezone.utc).isoformat(timespec="milliseconds")
                           if place >= 0 else "")
            if places.position is not None:  # every row has the same keys: null where there is no place
                keys = ("latitude", "longitude") if model.reference.position_kind == "gps" else ("x", "y", "z")
                row.update({key: round(float(v), 7) if place >= 0 else None for key, v in zip(keys, places.position[k])})
            rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    keys = ["image", "place_frame", "time", "latitude", "longitude", "x", "y", "z", "confidence", "not_on_route"]
    keys = [k for k in keys if any(k in r for r in rows)]

    def cell(row: dict, key: str) -> str:
        if key == "place_frame" and row[key] < 0:
            return "not on this route" if "not_on_route" in row else "no coherent match"
        value = row.get(key)
        return "" if value is None else str(value)

    table = [keys] + [[cell(r, k) for k in keys] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(keys))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in table)
