"""A traverse driven at another speed: the frames of a folder chosen as a vehicle at another pace would have
passed them, with the ground truth and the positions of the chosen frames.

    python tools/speed_variant.py winter/ winter-1.5x/ --factor 1.5            # every 1.5th frame
    python tools/speed_variant.py winter/ winter-slow/ --factor 0.67           # frames repeated
    python tools/speed_variant.py winter/ winter-mixed/ --profile --seed 0     # 0-2x in stretches, stops
    python tools/speed_variant.py winter/ w/ --factor 1.5 --gps route.csv      # + gps.csv of the chosen frames

A factor f takes source frames floor(0, f, 2f, ...): above 1 frames are skipped, below 1 repeated. The
profile drives stretches of 20 to 120 frames, each at a speed drawn from 0.3x to 2x or, one stretch in
five, stopped (the same frame again), from `--seed`. The target folder gets the chosen images (numbered in
order), `truth.csv` (columns query,reference: the source frame each one shows, for `evaluate
--ground-truth truth.csv`), and with `--gps` or `--odometry` a table of the chosen frames' rows keyed by
the new frame index (`gps.csv`, `odometry.csv`, for `convert --gps` / `--odometry`). Those keep the
source's positions, so that a stop stays at one place and the distance travelled follows the speed.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
from pathlib import Path

import numpy as np

IMAGES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def constant(n: int, factor: float) -> np.ndarray:
    """Source frames at a constant speed `factor` (source frames per new frame)."""
    if not 0 < factor <= 100:
        raise ValueError(f"the factor must be above 0 and at most 100, got {factor}")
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


def write_variant(source: Path, target: Path, picked: np.ndarray, tables: dict[str, Path] | None = None) -> int:
    """Write the chosen frames of `source` (name order) into the new folder `target`, with truth.csv and the
    chosen rows of each table (name -> CSV keyed by frame_index); returns how many frames."""
    files = sorted(p for p in Path(source).iterdir() if p.suffix.lower() in IMAGES)
    if not files:
        raise ValueError(f"{source}: no images")
    picked = np.asarray(picked, np.int64)
    if picked.size == 0 or picked.max() >= len(files):
        raise ValueError(f"{source}: {len(files)} images; the choice needs frames up to {int(picked.max(initial=0))}")
    target = Path(target)
    target.mkdir(parents=True)
    width = max(4, len(str(len(picked))))
    for i, j in enumerate(picked):
        shutil.copyfile(files[j], target / f"{i:0{width}d}{files[j].suffix.lower()}")
    with open(target / "truth.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["query", "reference"])
        w.writerows([i, int(j)] for i, j in enumerate(picked))
    for name, table in (tables or {}).items():
        header, rows, key = _rows(table)
        with open(target / f"{name}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for i, j in enumerate(picked):
                if int(j) in rows:
                    row = list(rows[int(j)])
                    row[key] = str(i)
                    w.writerow(row)
    return len(picked)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="a folder of images, one frame each, in name order")
    ap.add_argument("target", type=Path, help="the new folder to write (must not exist)")
    how = ap.add_mutually_exclusive_group(required=True)
    how.add_argument("--factor", type=float, help="a constant speed: source frames per new frame")
    how.add_argument("--profile", action="store_true", help="a random profile of speeds 0.3-2x with stops")
    ap.add_argument("--seed", type=int, default=0, help="seed of the profile (default 0)")
    ap.add_argument("--gps", type=Path, help="CSV keyed by frame_index: its rows of the chosen frames -> gps.csv")
    ap.add_argument("--odometry", type=Path, help="CSV keyed by frame_index -> odometry.csv")
    args = ap.parse_args()
    try:
        n = len([p for p in args.source.iterdir() if p.suffix.lower() in IMAGES]) if args.source.is_dir() else 0
        if n == 0:
            raise ValueError(f"{args.source}: not a folder of images")
        picked = constant(n, args.factor) if args.factor is not None else profile(n, args.seed)
        tables = {k: v for k, v in (("gps", args.gps), ("odometry", args.odometry)) if v is not None}
        count = write_variant(args.source, args.target, picked, tables)
    except (ValueError, OSError) as exc:
        print(f"speed_variant: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.target}: {count} frames from {n} (truth.csv{''.join(f', {k}.csv' for k in tables)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
