"""Which frames of its source a recording holds: their indices in the source (an image folder's files in
name order, a video's frames, a recording's messages), so that a frame keeps its index when others before
it were skipped as unreadable or by --every, and index ground truth still pairs the right frames.

Stored in the recording's `mcaplace.recording` metadata as `source_frames`: runs "first-last" or
"first-last:step", comma-separated ("0-11,13-299", "0-298:2").
"""

from __future__ import annotations

import numpy as np


def encode(indices) -> str:
    idx = np.asarray(indices, np.int64)
    runs, i = [], 0
    while i < len(idx):
        step = int(idx[i + 1] - idx[i]) if i + 1 < len(idx) else 1
        j = i + 1
        while j < len(idx) and idx[j] - idx[j - 1] == step:
            j += 1
        if step == 1 or j - i >= 3:  # a run; two frames a step apart read better as two
            first, last = int(idx[i]), int(idx[j - 1])
            runs.append(str(first) if first == last else f"{first}-{last}" + ("" if step == 1 else f":{step}"))
            i = j
        else:
            runs.append(str(int(idx[i])))
            i += 1
    return ",".join(runs)


def decode(text: str | None, n: int) -> np.ndarray:
    """The source indices of a recording's n frames (0..n-1 where nothing was recorded or it does not fit)."""
    if not text:
        return np.arange(n, dtype=np.int64)
    out = []
    try:
        for run in text.split(","):
            span, _, step = run.partition(":")
            first, _, last = span.partition("-")
            out.append(np.arange(int(first), int(last or first) + 1, int(step or 1), dtype=np.int64))
    except ValueError:
        return np.arange(n, dtype=np.int64)
    idx = np.concatenate(out) if out else np.zeros(0, np.int64)
    ok = len(idx) == n and (n < 2 or bool(np.all(np.diff(idx) > 0)))
    return idx if ok else np.arange(n, dtype=np.int64)
