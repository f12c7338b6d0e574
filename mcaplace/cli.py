"""Command line: argument parsing and error reporting, nothing else.

The options of every stage come from their declarations in `mcaplace.options`; the stages themselves are
imported only when their command runs. Bad input exits with status 2 and one line; an interrupt (SIGINT,
SIGTERM) with 130 / 143 after the stage has removed its temporary files and ended its workers.
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import os
import re
import signal
import sys
import traceback
from pathlib import Path

from mcaplace._version import __version__
from mcaplace import options as O
from mcaplace.errors import McaplaceError, Terminated, one_line
from mcaplace.io.store import is_url
from mcaplace.progress import set_quiet

logger = logging.getLogger(__name__)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)
        # "-5,10" and "-0.5" are values (reported by the option's own check), not unknown flags.
        self._negative_number_matcher = re.compile(r"^-\d[\d,.eE+-]*$|^-\.\d+$")

    def error(self, message):  # usage errors: one line, exit 2, like bad input
        # "--scales 15 40 85": the numbers after the first are left over; lists are written with commas.
        left = message.removeprefix("unrecognized arguments: ").split() if message.startswith("unrecognized") else []
        if left and all(re.fullmatch(r"[\d.]+", a) for a in left):
            message += " (a list is one value, its items separated by commas: --scales 15,40,85)"
        self.exit(2, f"{self.prog}: error: {message}\n")


def _output_file(text: str) -> Path:
    """`-o` of a command that writes one file: a file name, never a folder."""
    if text.endswith(("/", os.sep)) or (os.altsep and text.endswith(os.altsep)):
        raise argparse.ArgumentTypeError(f"{text!r} ends in a separator: name the output file, e.g. {text}out.mcap")
    return Path(text)


def _location(text: str):
    """A folder, or a store's URL (s3://bucket/prefix), kept as given."""
    return text if is_url(text) else Path(text)


def _common(p: argparse.ArgumentParser, writes: bool = True) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or info lines; warnings and errors only")
    if writes:
        p.add_argument("--overwrite", action="store_true", help="replace an existing output")


def _command(sub, name: str, help: str, example: str, func) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=help, epilog=f"example:\n  {example}")
    p.set_defaults(func=func, command=name)
    return p


# What each command reads, and whether it writes one file: checked before the stage (and numba, scikit-learn)
# is imported, so that a wrong path is reported at once.
INPUTS = {"convert": ("source",), "info": ("file",), "train": ("reference",), "match": ("model", "query"),
          "evaluate": ("matches",), "run": ("reference", "query"), "locate": ("model", "images"),
          "layout": ("files",), "live": ("model",)}
WRITES_FILE = ("convert", "train", "match", "layout")


def _check_paths(args) -> None:
    inputs = []
    for name in INPUTS.get(args.command, ()):
        value = getattr(args, name)
        inputs += value if isinstance(value, list) else [value]
    for path in inputs:
        if not path.exists():
            raise McaplaceError(path, "no such file or folder")
        if not (path.is_file() or path.is_dir()):  # a pipe nobody writes to would hang the read
            raise McaplaceError(path, "is neither a regular file nor a folder (a device, a pipe?)")
    if args.command in WRITES_FILE:
        from mcaplace.io.atomic import check_output  # the stage's own check, early

        check_output(args.output, args.overwrite, inputs)


# -- commands ------------------------------------------------------------------------------------------------
def _cmd_convert(args) -> int:
    opts = O.from_args(O.ConvertOptions, args)  # checked before the stage (and its imports) loads
    from mcaplace.stages import convert

    summary = convert.main(args.source, args.output, opts)
    print(f"{args.output}: {summary['frame_count']} frames"
          + (f", distance from {summary['distance_source']}" if summary["distance_source"] else ""))
    return 0


def _cmd_info(args) -> int:
    from mcaplace.stages import info

    result = info.main(args.file)
    print(json.dumps(result, indent=2) if args.json else info.format_text(result))
    return 0


def _cmd_train(args) -> int:
    opts = O.from_args(O.TrainOptions, args)
    from mcaplace.stages import train

    model = train.main(args.reference, args.output, opts)
    print(f"{args.output}: {sum(model.scales)} SVMs at scales {','.join(map(str, model.scales))} "
          f"({model.conf.name}, by {model.training.segment_by})")
    return 0


def _cmd_match(args) -> int:
    opts = O.from_args(O.MatchOptions, args)
    from mcaplace.stages import match

    summary = match.main(args.model, args.query, args.output, opts)
    print(f"{args.output}: {summary['answered']} of {summary['frames']} query frames have a place"
          + (f" ({summary['no_coherent_match']} {summary['unanswered']})" if summary["no_coherent_match"] else ""))
    return 0


def _cmd_evaluate(args) -> int:
    opts = O.from_args(O.EvaluateOptions, args)
    from mcaplace.stages import evaluate

    from mcaplace.evaluate.evaluation import format_table, ground_truth_line

    report = evaluate.main(args.matches, args.output, opts)
    print(format_table(report))
    print(ground_truth_line(report))
    print(f"wrote {args.output}/ ({', '.join(sorted(p.name for p in args.output.iterdir()))})")
    alone = opts.self_contained or opts.reference is not None  # the report then holds the answers' images
    shown = f"{args.output / 'report.mcap'}" if alone else \
        (f"{args.matches} and {args.output / 'report.mcap'} together (one timeline; with --reference the report "
         f"opens alone, the query, its answer and the true place side by side)")
    print(f"to view: open {shown} in Foxglove, with the layout of `mcaplace layout {args.output / 'report.mcap'}"
          f"{'' if alone else ' ' + str(args.matches)} -o layout.json`")
    return 0


def _cmd_run(args) -> int:
    parts = dict(convert=O.from_args(O.ConvertOptions, args), train=O.from_args(O.TrainOptions, args),
                 recognising=O.from_args(O.Recognising, args), evaluate=O.from_args(O.EvaluateOptions, args))
    from mcaplace.stages import run

    result = run.main(args.reference, args.query, args.output, run.RunOptions(**parts, overwrite=args.overwrite))
    print(run.summary_text(result))
    return 0


def _cmd_layout(args) -> int:
    from mcaplace.io import atomic_output
    from mcaplace.outputs.layouts import layout_for, write_layout

    data = layout_for(args.files)
    with atomic_output(args.output, args.overwrite, inputs=args.files) as tmp:
        write_layout(data, tmp)
    print(f"{args.output}: a Foxglove layout for {', '.join(p.name for p in args.files)} "
          "(in Foxglove: Layout > Import from file)")
    return 0


def _cmd_locate(args) -> int:
    from mcaplace.stages import locate

    rows = locate.main(args.model, args.images)
    print(json.dumps(rows, indent=2) if args.json else locate.format_table(rows))
    return 0


def _cmd_demo(args) -> int:
    from mcaplace.stages import run

    result = run.demo(args.output, overwrite=args.overwrite, jobs=args.jobs)
    print(run.summary_text(result))
    from mcaplace.resources import sample_dir
    print(run.DEMO_HINT.format(out=result["out_dir"], sample=sample_dir()))
    return 0


def _cmd_live(args) -> int:
    opts = O.from_args(O.LiveOptions, args)
    from mcaplace.stages import live

    def serving(url: str) -> None:
        print(f"serving {url}: in Foxglove, Open connection > Foxglove WebSocket > {url}; Ctrl-C ends the run",
              flush=True)

    summary = live.main(args.model, args.source, args.output, opts, on_serving=serving)
    print(f"{args.output or 'live'}: {summary['frames']} frames recognised ({summary['answered']} with a place), "
          f"{summary['dropped']} dropped behind the pace" + (", interrupted" if summary["interrupted"] else ""))
    global _EXIT_AT_ONCE
    _EXIT_AT_ONCE = True  # all is written and closed: nothing is left to tear down that a robot waits for
    # Stopped by a signal, as every command: 128 + the signal (the recording is kept, and says so); the
    # source's end: 0. A script tells the two apart.
    return 128 + int(summary["signal"]) if summary["interrupted"] else 0


# Set by a command whose outputs are all closed when it returns and which starts no processes (live): the
# process then ends without the interpreter's teardown of numba, FAISS and the rest, 0.3-0.8 s (seconds on
# a busy machine) after the run's last line, so that Ctrl-C ends a live run at once.
_EXIT_AT_ONCE = False


def entry() -> None:
    """The `mcaplace` command (and python -m mcaplace): main(), then exit."""
    code = main()
    if _EXIT_AT_ONCE:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


def _cmd_batch(args) -> int:
    opts = O.from_args(O.BatchOptions, args)
    from mcaplace.stages import batch

    summary = batch.main(args.manifest, args.output, opts)
    print(batch.format_summary(summary))
    print(f"wrote {summary.location}")
    if summary.failed:
        print(f"mcaplace: error: {summary.failed} of {summary.queries} queries failed (see the table and "
              "summary.parquet)", file=sys.stderr)
        return 2
    return 0


# -- the parser ------------------------------------------------------------------------------------------------
RUN_CONVERT = ("fps", "gps", "odometry", "skip_bad", "every", "max_frames", "topic")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mcaplace", description="Multi-scale SVM place recognition on MCAP recordings "
                                                  "(Chen et al., ICRA 2014).")
    parser.add_argument("--version", action="version", version=f"mcaplace {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    p = _command(sub, "convert", "image folder / video / MCAP recording -> mcaplace recording",
                 "mcaplace convert summer/ -o summer.mcap --fps 1 --gps route.csv", _cmd_convert)
    p.add_argument("source", type=Path, help="image folder, video file, or MCAP recording (e.g. a ROS 2 bag)")
    p.add_argument("-o", "--output", type=_output_file, required=True, help="the recording to write (.mcap)")
    O.add_arguments(p, O.ConvertOptions)
    _common(p)

    p = _command(sub, "info", "channels, counts, times, attachments and metadata of any MCAP file",
                 "mcaplace info model.mcap --json", _cmd_info)
    p.add_argument("file", type=Path, help="an MCAP file (a recording, a model, matches, a report)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    _common(p, writes=False)

    p = _command(sub, "train", "reference recording -> model (SVM arrays at several scales)",
                 "mcaplace train summer.mcap -o model.mcap   (the paper's method: --config paper)", _cmd_train)
    p.add_argument("reference", type=Path, help="the reference traverse (an MCAP recording)")
    p.add_argument("-o", "--output", type=_output_file, required=True, help="the model to write (.mcap)")
    O.add_arguments(p, O.TrainOptions, "training (docs/method.md steps 2-4)")
    _common(p)

    p = _command(sub, "match", "model + query recording -> matches (the query with the match streams added)",
                 "mcaplace match model.mcap winter.mcap -o matches.mcap --reference summer.mcap", _cmd_match)
    p.add_argument("model", type=Path, help="a model written by `mcaplace train`")
    p.add_argument("query", type=Path, help="the query traverse (an MCAP recording)")
    p.add_argument("-o", "--output", type=_output_file, required=True, help="the matches file to write (.mcap)")
    O.add_arguments(p, O.MatchOptions)
    _common(p)

    p = _command(sub, "evaluate", "matches -> report folder (precision-recall, baselines, plots, report.mcap)",
                 "mcaplace evaluate matches.mcap -o report --ground-truth index", _cmd_evaluate)
    p.add_argument("matches", type=Path, help="a matches file written by `mcaplace match`")
    p.add_argument("-o", "--output", type=Path, required=True, help="the report folder to write")
    O.add_arguments(p, O.EvaluateOptions, "evaluation")
    _common(p)

    p = _command(sub, "run", "convert (if needed), train, match and evaluate in one go",
                 "mcaplace run summer/ winter/ -o out --fps 1 --gps route.csv", _cmd_run)
    p.add_argument("reference", type=Path, help="reference: an MCAP recording, image folder or video")
    p.add_argument("query", type=Path, help="query: an MCAP recording, image folder or video")
    p.add_argument("-o", "--output", type=Path, required=True, help="the output folder to write")
    O.add_arguments(p, O.ConvertOptions, "conversion of inputs that are not MCAP", only=RUN_CONVERT)
    O.add_arguments(p, O.TrainOptions, "training (and the query's reading: topics, clock, descriptors)")
    O.add_arguments(p, O.Recognising, "recognition")
    O.add_arguments(p, O.EvaluateOptions, "evaluation", skip=("overwrite", "reference"))  # run's reference is its own
    _common(p)

    p = _command(sub, "locate", "where a few images were taken: the recognised place and confidence of each",
                 "mcaplace locate model.mcap photo.jpg clip_folder/ --json", _cmd_locate)
    p.add_argument("model", type=Path, help="a model written by `mcaplace train`")
    p.add_argument("images", nargs="+", type=Path,
                   help="image files (each located alone) or folders (each a short sequence, in name order)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    _common(p, writes=False)

    p = _command(sub, "layout", "a Foxglove layout for files mcaplace wrote, naming their own topics",
                 "mcaplace layout matches.mcap report/report.mcap -o layout.json", _cmd_layout)
    p.add_argument("files", nargs="+", type=Path,
                   help="a model, a matches file, or a matches file and its report (opened together in Foxglove)")
    p.add_argument("-o", "--output", type=_output_file, required=True, help="the layout to write (.json)")
    _common(p)

    p = _command(sub, "demo", "run the whole pipeline on the bundled Nordland sample", "mcaplace demo -o demo",
                 _cmd_demo)
    p.add_argument("-o", "--output", type=Path, default=Path("mcaplace-demo"), help="output folder (default mcaplace-demo)")
    p.add_argument("--jobs", type=O.INT.parse, default=0, help="processes for training (default 0: all cores)")
    _common(p)

    p = _command(sub, "live", "model + a recording, video, folder or camera -> places as it plays, shown in "
                              "Foxglove (WebSocket) and recorded", "mcaplace live model.mcap winter.mcap --rate 4 "
                              "-o live.mcap   (then in Foxglove: Open connection, ws://localhost:8765)", _cmd_live)
    p.add_argument("model", type=Path, help="a model written by `mcaplace train` (the default recogniser)")
    p.add_argument("source", help="an MCAP recording, ROS 2 bag folder, video or image folder; or a camera "
                                  "device number (0) or stream URL (rtsp://...)")
    p.add_argument("-o", "--output", type=_output_file, default=None,
                   help="record what is published (.mcap, as `match --online` writes it; closed on Ctrl-C)")
    O.add_arguments(p, O.LiveOptions)
    _common(p)

    p = _command(sub, "batch", "a manifest of routes and recordings as one Dask task graph",
                 "mcaplace batch routes.toml -o out --workers 2", _cmd_batch)
    p.add_argument("manifest", type=Path, help="TOML manifest: [defaults] and [[route]] entries (see docs/batch.md)")
    p.add_argument("-o", "--output", type=_location, required=True,
                   help="output folder, or a store's URL such as s3://bucket/prefix (reused: finished work is kept)")
    O.add_arguments(p, O.BatchOptions)
    _common(p)
    return parser


def _terminate(signum, frame):
    raise Terminated(signum)


SIGNAL_WORDS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated", signal.SIGHUP: "hung up"}


# errno values that are the file system refusing (not a bug): exit 2 with its own words and the path.
REFUSALS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EFBIG, errno.ENAMETOOLONG,
            errno.ENOTDIR, errno.EISDIR, errno.ELOOP, errno.EMFILE, errno.ENFILE}


def _internal(exc: BaseException) -> int:
    if os.environ.get("MCAPLACE_DEBUG"):
        traceback.print_exc()
    print(f"mcaplace: internal error: {type(exc).__name__}: {one_line(str(exc))} (set MCAPLACE_DEBUG=1 for details)",
          file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (2) and --help (0) as a return value, also when called in-process
        return int(exc.code or 0)
    except KeyboardInterrupt:  # before anything started: nothing to clean up
        return 128 + signal.SIGINT
    set_quiet(args.quiet)
    # SIGINT, SIGTERM and SIGHUP end every command alike: cleaned up like Ctrl-C, exit 128 + the signal
    # (130, 143, 129). A SIGINT the process inherited ignored (a background job of a non-interactive shell)
    # is honoured too: `kill -INT` from a script means what Ctrl-C means.
    ours = {signal.SIGTERM: _terminate, signal.SIGHUP: _terminate, signal.SIGINT: signal.default_int_handler}
    previous = {sig: signal.getsignal(sig) for sig in ours}
    if threading_is_main():
        for sig, handler in ours.items():
            signal.signal(sig, handler)
    try:
        _check_paths(args)
        return args.func(args)
    except McaplaceError as exc:
        print(f"mcaplace: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
        print(f"mcaplace: {SIGNAL_WORDS[signum]}; no partial output was left", file=sys.stderr)
        return 128 + int(signum)
    except BrokenPipeError:
        return 0
    except ModuleNotFoundError as exc:  # a broken install, not a bug of ours: say what to do
        print(f"mcaplace: error: the Python package {exc.name!r} is missing: reinstall mcaplace "
              f"(pip install --force-reinstall mcaplace, or pip install {exc.name})", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.errno not in REFUSALS:
            return _internal(exc)
        # The file system said no (full, read-only, not allowed): the user's to fix, like bad input.
        where = exc.filename or exc.filename2
        print(f"mcaplace: error: {one_line(where) + ': ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except RecursionError:
        print("mcaplace: error: an input is nested too deeply to read (JSON or TOML thousands of levels deep)",
              file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - a bug: one line, details with MCAPLACE_DEBUG=1
        return _internal(exc)
    finally:
        if threading_is_main():
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def threading_is_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
