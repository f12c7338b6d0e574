"""A long route from a short one: copies of a folder's traverse one after the other, each copy changed so that
no two are alike (brightness, contrast, a crop, and frames dropped at random), for measuring how the stages
scale with the route's length.

    python tools/long_route.py summer/ long-summer/ --copies 10 --seed 1
    python tools/long_route.py winter/ long-winter/ --copies 10 --seed 2 --truth truth.csv --of long-summer/

Every copy shows the same places, so that any copy's frame i is the true place of any copy's frame i:
`--truth FILE` writes the ground truth of this route as a query against the route written before into
`--of` (which must come from the same source length), with every copy's frame of the same place (several
rows per query, as `mcaplace evaluate --ground-truth FILE.csv` takes them). `frames.csv` in the target says
which source frame each new frame shows. Images keep their size; a copy's change is drawn from `--seed`
and the copy's number (brightness -25..25, contrast 0.8..1.2, a crop of up to 8 % either side, resized back,
and 0-8 % of its frames dropped).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import cv2
import numpy as np

IMAGES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def changed(img: np.ndarray, rng: np.random.Generator) -> callable:
    """The change of one copy: a function of an image."""
    alpha, beta = float(rng.uniform(0.8, 1.2)), float(rng.uniform(-25, 25))
    h, w = img.shape[:2]
    cx = int(rng.integers(0, int(0.08 * w) + 1))
    cy = int(rng.integers(0, int(0.08 * h) + 1))

    def apply(im: np.ndarray) -> np.ndarray:
        out = cv2.convertScaleAbs(im, alpha=alpha, beta=beta)
        crop = out[cy:h - cy or h, cx:w - cx or w]
        return cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA)

    return apply


def plan(n: int, copies: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """Per copy, its number and the source frames it keeps (in order)."""
    out = []
    for c in range(copies):
        rng = np.random.default_rng([seed, c])
        drop = float(rng.uniform(0.0, 0.08))
        keep = np.flatnonzero(rng.random(n) >= drop)
        out.append((c, keep))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="a folder of images, one frame each, in name order")
    ap.add_argument("target", type=Path, help="the new folder to write (must not exist)")
    ap.add_argument("--copies", type=int, default=10, help="copies of the source (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the copies' changes (default 0)")
    ap.add_argument("--truth", type=Path, help="write the ground truth against the route in --of to this CSV")
    ap.add_argument("--of", type=Path, help="the reference route (a folder this tool wrote) for --truth")
    args = ap.parse_args()
    try:
        files = sorted(p for p in args.source.iterdir() if p.suffix.lower() in IMAGES) if args.source.is_dir() else []
        if not files:
            raise ValueError(f"{args.source}: not a folder of images")
        if not 1 <= args.copies <= 1000:
            raise ValueError(f"--copies must be 1 to 1000, got {args.copies}")
        if (args.truth is None) != (args.of is None):
            raise ValueError("--truth and --of go together")
        reference = None
        if args.of is not None:
            with open(args.of / "frames.csv", newline="") as f:
                reference = [int(r["source"]) for r in csv.DictReader(f)]
        args.target.mkdir(parents=True)
        width = max(6, len(str(len(files) * args.copies)))
        rows, i = [], 0
        first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        for copy, keep in plan(len(files), args.copies, args.seed):
            apply = changed(first, np.random.default_rng([args.seed, copy, 1]))
            for j in keep:
                img = cv2.imread(str(files[j]), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise ValueError(f"{files[j]}: not an image")
                cv2.imwrite(str(args.target / f"{i:0{width}d}.png"), apply(img))
                rows.append((i, copy, int(j)))
                i += 1
        with open(args.target / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame_index", "copy", "source"])
            w.writerows(rows)
        if args.truth is not None:
            where: dict[int, list[int]] = {}
            for r, s in enumerate(reference):
                where.setdefault(s, []).append(r)
            with open(args.truth, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["query", "reference"])
                for q, _, s in rows:
                    w.writerows((q, r) for r in where.get(s, []))
    except (ValueError, OSError) as exc:
        print(f"long_route: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.target}: {len(rows)} frames ({args.copies} copies of {len(files)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
