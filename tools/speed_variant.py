"""A traverse driven another way: the frames of a folder chosen as a vehicle would have passed them at
another pace, backwards, turning round, over part of the route or with a detour to another place, with the
ground truth and the positions of the chosen frames.

    python tools/speed_variant.py winter/ winter-1.5x/ --factor 1.5            # every 1.5th frame
    python tools/speed_variant.py winter/ winter-slow/ --factor 0.67           # frames repeated
    python tools/speed_variant.py winter/ winter-tenth/ --factor 0.1 --blend   # frames cross-faded between
    python tools/speed_variant.py winter/ winter-mixed/ --profile --seed 0     # 0-2x in stretches, stops
    python tools/speed_variant.py winter/ winter-back/ --reverse               # the route driven backwards
    python tools/speed_variant.py winter/ w-turn/ --clip 1000:1200 --turn 1199 # forward, then back again
    python tools/speed_variant.py winter/ w-clip/ --clip 1700:150              # 150 frames from frame 1700
    python tools/speed_variant.py winter/ w-det/ --clip 0:2000 --detour 1000:other/:3000:300  # 300 frames elsewhere
    python tools/speed_variant.py winter/ w-gap/ --jump 1499:2500 --pause 1499:600  # resumed 600 s on, elsewhere
    python tools/speed_variant.py winter/ w/ --factor 1.5 --gps route.csv      # + gps.csv of the chosen frames

The choice is made in this order: the pace (`--factor` f takes source frames floor(0, f, 2f, ...): above 1
frames are skipped, below 1 repeated, or with `--blend` cross-faded from the two source frames either side
(as a camera at a higher frame rate, or a slower drive filmed smoothly, sees the way between them; its truth
is the nearer frame); `--profile` drives stretches of 20 to 120 frames, each at a speed drawn from 0.3x to
2x or, one stretch in five, stopped, from `--seed`), then `--clip START:LENGTH` (of the paced
frames), `--reverse`, `--turn AT` (after the chosen frame AT, the same frames again backwards: the vehicle
turns round and drives back), `--jump AT:START` (after the chosen frame AT, the chosen frames from START on:
a stretch skipped, or driven again) and `--detour AT:FOLDER:START:LENGTH` (after the chosen frame AT, LENGTH
frames of another folder from its frame START: a place the route never passes). `--pause AT:SECONDS` writes
`times.csv` (frame_index,time: a frame a second, and SECONDS more after the new frame AT), for `convert
--timestamps`: a recording paused and resumed.

The target folder gets the chosen images (numbered in order), `truth.csv` (columns query,reference: the
source frame each one shows, for `evaluate --ground-truth truth.csv`; a detour's frames have no row: they are
on no place of the route), `offroute.csv` (the detour's query frames, where there is one), and with `--gps`
or `--odometry` a table of the chosen frames' rows keyed by the new frame index (`gps.csv`, `odometry.csv`,
for `convert --gps` / `--odometry`; `--detour-gps` gives the detour folder's). Those keep the source's
positions, so that a stop stays at one place and the distance travelled follows the frames.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def constant(n: int, factor: float, blend: bool = False) -> np.ndarray:
    """Source frames at a constant speed `factor` (source frames per new frame); with `blend`, the positions
    between them (fractional: write_variant cross-fades the frames either side)."""
    if not 0 < factor <= 100:
        raise ValueError(f"the factor must be above 0 and at most 100, got {factor}")
    if blend:
        return np.arange(0, n - 1 + 1e-9, factor)
    picked = np.floor(np.arange(0, n, factor) + 1e-9).astype(np.int64)
    return picked[picked < n]


def profile(n: int, seed: int = 0, shortest: int = 20, longest: int = 120, fastest: float = 2.0,
            stops: float = 0.2) -> np.ndarray:
    """Source frames along a random speed profile: stretches of `shortest` to `longest` new frames, each
    stopped (probability `stops`) or at a speed drawn from 0.3 to `fastest`."""
    rng = np.random.default_rng(seed)
    position, picked = 0.0, []
    while position < n:
        length = int(rng.integers(shortest, longest + 1))
        speed = 0.0 if rng.random() < stops else float(rng.uniform(0.3, fastest))
        for _ in range(length):
            if position >= n:
                break
            picked.append(int(position))
            position += speed
    return np.asarray(picked, np.int64)


def clip(picked: np.ndarray, start: int, length: int) -> np.ndarray:
    if start < 0 or length < 1 or start >= len(picked):
        raise ValueError(f"a clip of {length} frames from frame {start}: there are {len(picked)}")
    return picked[start:start + length]


def jump(picked: np.ndarray, at: int, start: int) -> np.ndarray:
    """The chosen frames to `at`, then those from `start` on (a stretch skipped, or driven again)."""
    if not (0 <= at < len(picked) and 0 <= start < len(picked)):
        raise ValueError(f"--jump {at}:{start}: the traverse has {len(picked)} frames")
    return np.concatenate([picked[:at + 1], picked[start:]])


def pause(count: int, at: int, seconds: float) -> list[float]:
    """The times (s) of `count` frames a second apart, `seconds` more after frame `at` (a pause)."""
    if not (0 <= at < count - 1 and seconds > 0):
        raise ValueError(f"--pause {at}:{seconds}: a pause after one of the first {count - 1} frames, of seconds > 0")
    return [i + (seconds if i > at else 0.0) for i in range(count)]


def write_times(target: Path, times: list[float]) -> None:
    """times.csv (frame_index,time), for `convert --timestamps`."""
    with open(Path(target) / "times.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame_index", "time"])
        w.writerows([i, f"{t:.6f}"] for i, t in enumerate(times))


def _pair(flag: str, text: str, names: str, second=int) -> tuple:
    """A flag's two numbers A:B (`names` says which, for the error)."""
    first, colon, value = text.partition(":")
    try:
        if not colon:
            raise ValueError
        return int(first), second(value)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected {names}") from None


def turn(picked: np.ndarray, at: int) -> np.ndarray:
    """Forward to the chosen frame `at`, then the same frames backwards (turning round there)."""
    if not 0 <= at < len(picked):
        raise ValueError(f"--turn {at}: the traverse has {len(picked)} frames")
    return np.concatenate([picked[:at + 1], picked[:at][::-1]])


@dataclass(frozen=True)
class Detour:
    """LENGTH frames of another folder from its frame START, after the chosen frame AT."""

    at: int
    folder: Path
    start: int
    length: int

    @classmethod
    def parse(cls, text: str) -> "Detour":
        parts = text.split(":")
        try:
            if len(parts) < 4:
                raise ValueError
            return cls(int(parts[0]), Path(":".join(parts[1:-2])), int(parts[-2]), int(parts[-1]))
        except ValueError:
            raise ValueError(f"--detour {text!r}: expected AT:FOLDER:START:LENGTH") from None


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGES)


def _rows(table: Path) -> tuple[list[str], dict[int, list[str]], int]:
    """A CSV's header, its rows by frame index, and the index column."""
    with open(table, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        names = [h.strip().lower() for h in header]
        if "frame_index" not in names:
            raise ValueError(f"{table}: a frame_index column is needed to follow the chosen frames")
        key = names.index("frame_index")
        return header, {int(row[key]): row for row in reader if row}, key


def _write_frame(files: list[Path], position: float, out: Path) -> None:
    """Source frame `position`, copied, or cross-faded from the frames either side where it lies between."""
    j = int(np.floor(position))
    share = position - j
    if share < 1e-9 or j + 1 >= len(files):
        shutil.copyfile(files[j], out)
        return
    import cv2

    a, b = (cv2.imread(str(files[k]), cv2.IMREAD_UNCHANGED) for k in (j, j + 1))
    if a is None or b is None or a.shape != b.shape:
        raise ValueError(f"{files[j].parent}: frames {j} and {j + 1} cannot be read as images of one size")
    if not cv2.imwrite(str(out), cv2.addWeighted(a, 1.0 - share, b, share, 0.0)):
        raise ValueError(f"{out}: could not be written")


def write_variant(source: Path, target: Path, picked: np.ndarray, tables: dict[str, Path] | None = None,
                  detour: Detour | None = None, detour_tables: dict[str, Path] | None = None) -> int:
    """Write the chosen frames of `source` (name order) into the new folder `target`, with truth.csv and the
    chosen rows of each table (name -> CSV keyed by frame_index), a detour's frames after the chosen frame
    `detour.at` (with offroute.csv, and their rows of `detour_tables`); returns how many frames. A position
    between two source frames (constant(..., blend=True)) is their cross-fade, and its truth and rows the
    nearer one's."""
    files = _images(source)
    if not files:
        raise ValueError(f"{source}: no images")
    picked = np.asarray(picked, np.float64)
    if picked.size == 0 or picked.max() > len(files) - 1 or picked.min() < 0:
        raise ValueError(f"{source}: {len(files)} images; the choice needs frames up to {int(np.ceil(picked.max(initial=0)))}")
    # Each new frame: (folder's files, frame position, whether it is the route's own).
    order = [(files, float(j), True) for j in picked]
    if detour is not None:
        other = _images(detour.folder)
        if not other:
            raise ValueError(f"{detour.folder}: no images")
        if not 0 <= detour.at < len(order) or detour.start < 0 or detour.start + detour.length > len(other):
            raise ValueError(f"--detour: after frame {detour.at} of {len(order)}, frames {detour.start}.."
                             f"{detour.start + detour.length - 1} of {detour.folder}'s {len(other)}")
        order = (order[:detour.at + 1] + [(other, float(detour.start + k), False) for k in range(detour.length)]
                 + order[detour.at + 1:])
    target = Path(target)
    target.mkdir(parents=True)
    width = max(4, len(str(len(order))))
    for i, (folder, j, _) in enumerate(order):
        _write_frame(folder, j, target / f"{i:0{width}d}{folder[int(j)].suffix.lower()}")
    order = [(folder, int(np.floor(j + 0.5)), own) for folder, j, own in order]
    with open(target / "truth.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["query", "reference"])
        w.writerows([i, j] for i, (_, j, own) in enumerate(order) if own)
    if detour is not None:
        with open(target / "offroute.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["query"])
            w.writerows([i] for i, (_, _, own) in enumerate(order) if not own)
    for name, table in (tables or {}).items():
        header, rows, key = _rows(table)
        other_rows = _rows(detour_tables[name])[1] if detour_tables and name in detour_tables else {}
        with open(target / f"{name}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for i, (_, j, own) in enumerate(order):
                row = (rows if own else other_rows).get(j)
                if row is not None:
                    row = list(row)
                    row[key] = str(i)
                    w.writerow(row)
    return len(order)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="a folder of images, one frame each, in name order")
    ap.add_argument("target", type=Path, help="the new folder to write (must not exist)")
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--factor", type=float, help="a constant speed: source frames per new frame")
    how.add_argument("--profile", action="store_true", help="a random profile of speeds 0.3-2x with stops")
    ap.add_argument("--blend", action="store_true",
                    help="with --factor below 1: new frames between two source frames cross-faded from them, not repeated")
    ap.add_argument("--seed", type=int, default=0, help="seed of the profile (default 0)")
    ap.add_argument("--clip", metavar="START:LENGTH", help="only LENGTH frames from frame START (of the paced frames)")
    ap.add_argument("--reverse", action="store_true", help="the frames backwards: the route driven the other way")
    ap.add_argument("--turn", type=int, metavar="AT", help="after the chosen frame AT, the same frames backwards")
    ap.add_argument("--jump", metavar="AT:START", help="after the chosen frame AT, the chosen frames from START on")
    ap.add_argument("--pause", metavar="AT:SECONDS", help="times.csv with a pause of SECONDS after the new frame AT")
    ap.add_argument("--detour", metavar="AT:FOLDER:START:LENGTH",
                    help="after the chosen frame AT, LENGTH frames of FOLDER from its frame START")
    ap.add_argument("--gps", type=Path, help="CSV keyed by frame_index: its rows of the chosen frames -> gps.csv")
    ap.add_argument("--odometry", type=Path, help="CSV keyed by frame_index -> odometry.csv")
    ap.add_argument("--detour-gps", type=Path, help="the detour folder's GPS CSV (keyed by its frame_index)")
    args = ap.parse_args()
    try:
        n = len(_images(args.source)) if args.source.is_dir() else 0
        if n == 0:
            raise ValueError(f"{args.source}: not a folder of images")
        if args.blend and (args.factor is None or args.factor >= 1):
            raise ValueError("--blend is for a --factor below 1 (frames between the source's)")
        if args.factor is not None:
            picked = constant(n, args.factor, args.blend)
        elif args.profile:
            picked = profile(n, args.seed)
        else:
            picked = np.arange(n)
        if args.clip:
            start, length = _pair("--clip", args.clip, "START:LENGTH")
            try:
                picked = clip(picked, start, length)
            except ValueError as exc:
                raise ValueError(f"--clip {args.clip!r}: {exc}") from None
        if args.reverse:
            picked = picked[::-1]
        if args.turn is not None:
            picked = turn(picked, args.turn)
        if args.jump:
            picked = jump(picked, *_pair("--jump", args.jump, "AT:START"))
        detour = Detour.parse(args.detour) if args.detour else None
        tables = {k: v for k, v in (("gps", args.gps), ("odometry", args.odometry)) if v is not None}
        detour_tables = {"gps": args.detour_gps} if args.detour_gps else None
        # The pause's times are checked before anything is written.
        times = (pause(len(picked) + (detour.length if detour else 0), *_pair("--pause", args.pause, "AT:SECONDS", float))
                 if args.pause else None)
        count = write_variant(args.source, args.target, picked, tables, detour, detour_tables)
        if times is not None:
            write_times(args.target, times)
    except (ValueError, OSError) as exc:
        print(f"speed_variant: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.target}: {count} frames from {n} (truth.csv{', offroute.csv' if args.detour else ''}"
          f"{''.join(f', {k}.csv' for k in tables)}{', times.csv' if times else ''})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
