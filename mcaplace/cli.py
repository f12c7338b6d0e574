"""Command line: argument parsing and error reporting (exit 2 with one line for bad input), nothing else."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import traceback
from pathlib import Path

from mcaplace import __version__
from mcaplace.errors import McaplaceError
from mcaplace.progress import set_quiet

logger = logging.getLogger("mcaplace")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # usage errors: one line, exit 2, like bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or info; warnings and errors only")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")


def _convert_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", type=Path, help="image folder, video file, or MCAP recording (e.g. a ROS 2 bag)")
    p.add_argument("-o", "--output", type=Path, required=True, help="output .mcap")
    p.add_argument("--topic", help="image topic of an MCAP input (needed when it has several)")
    p.add_argument("--fps", type=float, help="frame rate for frame times (image folders default to 1)")
    p.add_argument("--start-time", help="time of frame 0 with --fps: ISO 8601 or integer ns (default 0)")
    p.add_argument("--timestamps", type=Path, help="CSV: file name or frame index -> time")
    p.add_argument("--every", type=int, default=1, help="keep every Nth frame")
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    p.add_argument("--name", help="route / traverse name (default: the source's name)")
    p.add_argument("--odometry", type=Path, help="CSV: time or frame index, x, y[, z][, yaw | qx, qy, qz, qw]")
    p.add_argument("--gps", type=Path, help="CSV: time or frame index, latitude, longitude[, altitude]")
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality of video frames (default 90)")
    p.add_argument("--lossless", action="store_true", help="store video frames as PNG")
    p.add_argument("--skip-bad", action="store_true", help="skip unreadable images and report how many")


def _cmd_convert(args) -> int:
    from mcaplace.stages import convert

    opts = convert.ConvertOptions(
        topic=args.topic, fps=args.fps, start_time=args.start_time, timestamps=args.timestamps, every=args.every,
        max_frames=args.max_frames, name=args.name, odometry=args.odometry, gps=args.gps,
        jpeg_quality=args.jpeg_quality, lossless=args.lossless, skip_bad=args.skip_bad, overwrite=args.overwrite)
    summary = convert.main(args.source, args.output, opts)
    print(f"{args.output}: {summary['frame_count']} frames"
          + (f", distance from {summary['distance_source']}" if summary["distance_source"] else ""))
    return 0


def _cmd_info(args) -> int:
    from mcaplace.stages import info

    result = info.main(args.file)
    print(json.dumps(result, indent=2) if args.json else info.format_text(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mcaplace", description="Multi-scale SVM place recognition on MCAP recordings.")
    parser.add_argument("--version", action="version", version=f"mcaplace {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("convert", help="image folder / video / MCAP -> mcaplace recording")
    _convert_args(p)
    _common(p)
    p.set_defaults(func=_cmd_convert)

    p = sub.add_parser("info", help="channels, counts, times, attachments and metadata of any MCAP file")
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON")
    _common(p)
    p.set_defaults(func=_cmd_info)

    from mcaplace import commands  # the algorithm stages register themselves here

    commands.register(sub, _common)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    set_quiet(args.quiet)
    try:
        return args.func(args)
    except McaplaceError as exc:
        print(f"mcaplace: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mcaplace: interrupted; no partial output was left", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # noqa: BLE001 - a bug: one line, details with MCAPLACE_DEBUG=1
        if os.environ.get("MCAPLACE_DEBUG"):
            traceback.print_exc()
        print(f"mcaplace: internal error: {type(exc).__name__}: {exc} (set MCAPLACE_DEBUG=1 for details)",
              file=sys.stderr)
        return 1
