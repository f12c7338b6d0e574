"""`mcaplace run` (convert what is not MCAP, train, match, evaluate) and `mcaplace demo` (run on the
bundled Nordland sample)."""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcaplace.errors import McaplaceError
from mcaplace.io import atomic_output
from mcaplace.io.sources import source_kind
from mcaplace.options import (ConvertOptions, EvaluateOptions, MatchOptions, OptionError, Recognising, TrainOptions, build,
                              shared_table_problem)
from mcaplace.outputs.layouts import layout_for, write_layout
from mcaplace.resources import sample_dir
from mcaplace.stages import convert, evaluate, match, train
from mcaplace.evaluate.evaluation import format_table, ground_truth_line

logger = logging.getLogger(__name__)

DEMO_HINT = """
In Foxglove you will see the winter query beside the summer frame it was recognised as and beside the
true place (framed in the verdict's colour), the verdict of the moment (CORRECT, WRONG, WRONG unsure, NOT
ON ROUTE) and the verdicts along the whole route (green, red, pink, orange), the recognised and the true
reference frame, the error in frames and metres and the confidence against time with "now" marked, the
map following the query with a line from each frame to where it was recognised (green correct, red
wrong), the evaluation's message, the PR curves and the log, which starts with the figures. The paper's
method on the same sample: mcaplace run {sample}/summer {sample}/winter -o paper --config paper --scales 10,20,40 --fps 1
"""


def view_hint(out_dir: str | os.PathLike) -> str:
    """What to open in Foxglove, and how (the report opens alone; self-contained, it carries the matches too)."""
    out = Path(out_dir)
    return (f"to view: open {out / 'report' / 'report.mcap'} in Foxglove (app.foxglove.dev or the desktop app: Open "
            f"local file(s)), then Layout > Import from file: {out / 'mcaplace-layout.json'} (matches-layout.json and "
            f"model-layout.json are the layouts of those files alone)")


@dataclass
class RunOptions:
    convert: ConvertOptions = field(default_factory=ConvertOptions)
    train: TrainOptions = field(default_factory=TrainOptions)
    recognising: Recognising = field(default_factory=Recognising)
    evaluate: EvaluateOptions = field(default_factory=EvaluateOptions)
    overwrite: bool = False


def _as_recording(source: Path, out: Path, name: str, opts: ConvertOptions) -> Path:
    if source_kind(source) == "mcap":
        return source
    convert.main(source, out, opts.replace(name=name, overwrite=True))
    return out


def _cached(opts, recording: Path, work: Path):
    """A stage's options for a recording of this run: a feature cache beside a recording converted into the
    run's own folder would never be read again (a new run converts again), so it is written only beside
    the user's own recordings, or to --cache-dir."""
    return opts if opts.cache_dir is not None or recording.parent != work else opts.replace(cache=False)


def main(reference: str | os.PathLike, query: str | os.PathLike, out_dir: str | os.PathLike,
         opts: RunOptions | None = None) -> dict:
    opts = opts or RunOptions()
    reference, query, out_dir = Path(reference), Path(query), Path(out_dir)
    for p in (reference, query):
        if not p.exists():
            raise McaplaceError(p, "no such file or folder")
    problem = shared_table_problem(opts.train.descriptors, "run")
    if problem:
        raise OptionError("descriptors", problem)
    # The query is read as the reference is: the same topics, clock and descriptors (tables by their {stem}).
    tables = {"reference": opts.train.descriptors_for(reference), "query": opts.train.descriptors_for(query)}
    train_opts = opts.train.replace(descriptors=tables["reference"], overwrite=True)
    match_opts = build(MatchOptions, {**vars(opts.train), **vars(opts.recognising)}, descriptors=tables["query"],
                       overwrite=True)
    inputs = (reference, query, opts.convert.gps, opts.convert.odometry, opts.evaluate.truth_file, *tables.values())
    started = time.perf_counter()
    # The stages write into a hidden folder beside the output, renamed into place when all succeeded.
    with atomic_output(out_dir, opts.overwrite, directory=True, inputs=inputs) as work:
        ref = _as_recording(reference, work / "reference.mcap", reference.stem, opts.convert)
        qry = _as_recording(query, work / "query.mcap", query.stem, opts.convert)
        model = work / "model.mcap"
        train.main(ref, model, _cached(train_opts, ref, work))
        matches = work / "matches.mcap"
        # The answers' images go to the report (query, answer and true place, opening alone), not also to
        # the matches: a run writes them once.
        match.main(model, qry, matches, _cached(match_opts, qry, work), source=query)
        if qry != query:
            # matches.mcap carries every channel of the query converted for it: a second copy of its frames
            # (as large as the query itself) is not kept; matches.mcap is a recording `match` reads too.
            qry.unlink()
        report = evaluate.main(matches, work / "report", opts.evaluate.replace(overwrite=True, reference=ref))
        # One layout per kind of file, naming the files' own topics: the report (with its matches) first.
        for name, files in (("mcaplace-layout.json", [work / "report" / "report.mcap"]), ("matches-layout.json", [matches]),
                            ("model-layout.json", [model])):
            write_layout(layout_for(files), work / name)
    files = {"model": out_dir / "model.mcap", "matches": out_dir / "matches.mcap", "report": out_dir / "report",
             "layout": out_dir / "mcaplace-layout.json"}
    for name in ("reference", "query"):
        if (out_dir / f"{name}.mcap").exists():
            files[name] = out_dir / f"{name}.mcap"
    return {"out_dir": str(out_dir), "files": {k: str(v) for k, v in files.items()}, "report": report,
            "seconds": round(time.perf_counter() - started, 1), "self_contained": opts.evaluate.self_contained}


def demo(out_dir: str | os.PathLike = "mcaplace-demo", overwrite: bool = False, jobs: int = 0) -> dict:
    """The whole pipeline on the bundled sample: 300 Nordland frames, summer reference, winter query."""
    sample = sample_dir()
    opts = RunOptions(
        convert=ConvertOptions(fps=1.0, gps=sample / "gps.csv"),
        train=TrainOptions(jobs=jobs),
        # One file to open, in any viewer (Studio 1.48 opens one file at a time): the sample's copy is small.
        evaluate=EvaluateOptions(ground_truth="index", self_contained=True),
        overwrite=overwrite)
    logger.info("demo: Nordland sample (NRK, CC BY 3.0), summer as reference, winter as query, default recogniser")
    return main(sample / "summer", sample / "winter", out_dir, opts)


def summary_text(result: dict) -> str:
    lines = [format_table(result["report"]), "", ground_truth_line(result["report"]),
             f"finished in {result['seconds']} s; wrote:"]
    lines += [f"  {name:<10} {path}" for name, path in result["files"].items()]
    lines.append(view_hint(result["out_dir"]))
    return "\n".join(lines)
