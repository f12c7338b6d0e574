"""A traverse seen from a shifted viewpoint: every image of a folder cropped by a fraction of its width from
one side and resized back to its size (a camera moved sideways, or turned slightly, on the same route).
The benchmarks and `reproduce_paper.py` make their viewpoint-change query this way; use it to ask the same of
your own routes.

    python tools/shift_view.py winter/ winter-shifted/ [--fraction 0.12] [--side left]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

IMAGES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def shift_folder(source: Path, target: Path, fraction: float = 0.12, side: str = "left") -> int:
    """Write the shifted images of `source` (in name order) into the new folder `target`; returns how many."""
    import cv2

    if not 0 < fraction < 1:
        raise ValueError(f"the fraction must be between 0 and 1, got {fraction}")
    files = sorted(p for p in Path(source).iterdir() if p.suffix.lower() in IMAGES)
    if not files:
        raise ValueError(f"{source}: no images")
    target = Path(target)
    target.mkdir(parents=True)
    for p in files:
        im = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if im is None:
            raise ValueError(f"{p}: not a readable image")
        cut = int(round(fraction * im.shape[1]))
        kept = im[:, cut:] if side == "left" else im[:, :im.shape[1] - cut]
        cv2.imwrite(str(target / p.name), cv2.resize(kept, (im.shape[1], im.shape[0]), interpolation=cv2.INTER_AREA))
    return len(files)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path, help="a folder of images")
    ap.add_argument("target", type=Path, help="the new folder to write (must not exist)")
    ap.add_argument("--fraction", type=float, default=0.12, help="share of the width cropped (default 0.12)")
    ap.add_argument("--side", choices=("left", "right"), default="left", help="the side cropped (default left)")
    args = ap.parse_args()
    try:
        n = shift_folder(args.source, args.target, args.fraction, args.side)
    except (ValueError, OSError) as exc:
        print(f"shift_view: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.target}: {n} images")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
