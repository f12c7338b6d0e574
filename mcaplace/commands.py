"""Subcommands of the algorithm stages (train, match, evaluate, run, demo)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:  # argparse turns this into a one-line usage error with exit status 2
        raise argparse.ArgumentTypeError(f"comma-separated segment counts expected, got {text!r}") from None


def _negatives(text: str) -> int | None:
    return None if text == "all" else int(text)


def _components(text: str) -> int | float:
    return float(text) if "." in text else int(text)


def train_args(p) -> None:
    g = p.add_argument_group("training (method.md steps 2-4)")
    g.add_argument("--features", default="pca", help="descriptor configuration: pca or gist (default pca)")
    g.add_argument("--pca-components", type=_components, help="PCA components (int) or variance fraction (e.g. 0.9)")
    g.add_argument("--scales", type=_ints, help="segments per traverse, e.g. 15,40,85 (default)")
    g.add_argument("--finest", type=float, help="scale ladder: finest segment size in frames (with --ratio)")
    g.add_argument("--ratio", type=float, help="scale ladder: ratio between consecutive scales, e.g. 1.414")
    g.add_argument("--levels", type=int, default=3, help="scale ladder: number of scales (default 3)")
    g.add_argument("--segment-by", choices=("frames", "time", "distance"), default="frames")
    g.add_argument("--negatives", type=_negatives, default=9, help="negative segments per SVM, or 'all' (default 9)")
    g.add_argument("--include-neighbours", action="store_true", help="allow a segment's neighbours as negatives")
    g.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    g.add_argument("--grid", default="paper", help="C x gamma grid: paper (12 x 15) or coarse")
    g.add_argument("--firing", choices=("logistic", "platt"), default="logistic",
                   help="firing score from the mean decision value: logistic (default) or each SVM's Platt sigmoid")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--jobs", type=int, default=1, help="processes for SVM training (0 = all cores)")
    g.add_argument("--threads", type=int, default=1,
                   help="threads per SVM's grid search (its gammas in parallel); results do not depend on it")
    g.add_argument("--no-cache", action="store_true", help="do not read or write feature caches")


def train_options(args):
    from mcaplace.stages.train import TrainOptions

    return TrainOptions(features=args.features, pca_components=args.pca_components, scales=args.scales,
                        finest=args.finest, ratio=args.ratio, levels=args.levels, segment_by=args.segment_by,
                        negatives=args.negatives, exclude_neighbours=not args.include_neighbours, folds=args.folds,
                        grid=args.grid, firing=args.firing, seed=args.seed, jobs=args.jobs, threads=args.threads,
                        topic=getattr(args, "topic", None),
                        cache=not args.no_cache, overwrite=args.overwrite)


def _cmd_train(args) -> int:
    from mcaplace.stages import train

    model = train.main(args.reference, args.output, train_options(args))
    print(f"{args.output}: {sum(model.scales)} SVMs at scales {','.join(map(str, model.scales))} "
          f"({model.conf['name']}, by {model.params['segment_by']})")
    return 0


def _cmd_match(args) -> int:
    from mcaplace.stages import match

    summary = match.main(args.model, args.query, args.output, match.MatchOptions(
        reference=args.reference, topic=args.topic, cache=not args.no_cache, overwrite=args.overwrite))
    print(f"{args.output}: {summary['coherent']} of {summary['finest_segments']} finest query segments matched "
          f"coherently ({summary['no_coherent_match']} no coherent match)")
    return 0


def register(sub, common) -> None:
    p = sub.add_parser("train", help="reference recording -> model (SVM arrays at several scales)")
    p.add_argument("reference", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="model .mcap")
    p.add_argument("--topic", help="image topic (needed when the recording has several)")
    train_args(p)
    common(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("match", help="model + query recording -> matches .mcap")
    p.add_argument("model", type=Path)
    p.add_argument("query", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="matches .mcap")
    p.add_argument("--reference", type=Path, help="the reference recording, for the side-by-side match image")
    p.add_argument("--topic", help="query image topic")
    p.add_argument("--no-cache", action="store_true")
    common(p)
    p.set_defaults(func=_cmd_match)

    register_more(sub, common)

    p = sub.add_parser("demo", help="run the whole pipeline on the bundled Nordland sample")
    p.add_argument("-o", "--output", type=Path, default=Path("mcaplace-demo"), help="output folder (default mcaplace-demo)")
    p.add_argument("--jobs", type=int, default=0, help="processes for training (default: all cores)")
    common(p)
    p.set_defaults(func=_cmd_demo)


def evaluate_args(p) -> None:
    g = p.add_argument_group("evaluation")
    g.add_argument("--ground-truth", default="index",
                   help="index (frame i matches frame i; default), position (GPS/poses of both), or a CSV file "
                        "of query index -> reference index(es)")
    g.add_argument("--tolerance", type=int, default=0, help="ground-truth tolerance in frames (default 0)")
    g.add_argument("--segment-tolerance", type=int, default=0, help="accept answers this many segments off")
    g.add_argument("--metres", type=float, default=250.0, help="position ground truth radius (default 250 m)")
    g.add_argument("--seq-length", type=int, default=10, help="SeqSLAM baseline sequence length in frames")
    g.add_argument("--no-baselines", action="store_true", help="skip the nearest-neighbour and SeqSLAM baselines")


def evaluate_options(args):
    from mcaplace.stages.evaluate import EvaluateOptions

    return EvaluateOptions(ground_truth=args.ground_truth, tolerance=args.tolerance,
                           segment_tolerance=args.segment_tolerance, metres=args.metres, seq_length=args.seq_length,
                           baselines=not args.no_baselines, overwrite=args.overwrite)


def _cmd_evaluate(args) -> int:
    from mcaplace.stages import evaluate

    report = evaluate.main(args.matches, args.output, evaluate_options(args))
    print(evaluate.format_table(report))
    print(f"wrote {args.output}/ (metrics.json, per_query/pr_curves/scores.parquet, *.png, report.mcap)")
    return 0


def _cmd_run(args) -> int:
    from mcaplace.stages import run

    result = run.main(args.reference, args.query, args.output, run.RunOptions(
        convert=_convert_options(args), train=train_options(args), evaluate=evaluate_options(args),
        overwrite=args.overwrite))
    print(run.summary_text(result))
    return 0


def _cmd_demo(args) -> int:
    from mcaplace.stages import run

    result = run.demo(args.output, overwrite=args.overwrite, jobs=args.jobs)
    print(run.summary_text(result))
    print(run.DEMO_HINT.format(out=result["out_dir"]))
    return 0


def _convert_options(args):
    from mcaplace.stages.convert import ConvertOptions

    return ConvertOptions(fps=args.fps, gps=args.gps, odometry=args.odometry, skip_bad=args.skip_bad)


def _cmd_batch(args) -> int:
    from mcaplace.stages import batch

    rows = batch.main(args.manifest, args.output, batch.BatchOptions(
        scheduler=args.scheduler, workers=args.workers, overwrite=args.overwrite, quiet=args.quiet))
    print(batch.format_summary(rows))
    print(f"wrote {args.output}/summary.parquet")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        import sys
        print(f"mcaplace: error: {len(failed)} of {len(rows)} queries failed (see the table and summary.parquet)",
              file=sys.stderr)
        return 2
    return 0


def register_more(sub, common) -> None:
    p = sub.add_parser("batch", help="a manifest of routes and recordings as one Dask task graph")
    p.add_argument("manifest", type=Path, help="TOML manifest: [defaults] and [[route]] entries")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder (reused: finished work is kept)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--workers", type=int, help="worker processes of the local cluster (default: all cores)")
    common(p)
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("evaluate", help="matches .mcap -> report folder (precision-recall, baselines, plots)")
    p.add_argument("matches", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="report folder")
    evaluate_args(p)
    common(p)
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("run", help="convert (if needed), train, match and evaluate in one go")
    p.add_argument("reference", type=Path, help="reference recording, image folder or video")
    p.add_argument("query", type=Path, help="query recording, image folder or video")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--topic", help="image topic of MCAP inputs")
    c = p.add_argument_group("conversion of non-MCAP inputs")
    c.add_argument("--fps", type=float, help="frame rate of image folders / videos without times")
    c.add_argument("--gps", type=Path, help="GPS CSV for both inputs (e.g. Nordland's route file)")
    c.add_argument("--odometry", type=Path, help="odometry CSV for both inputs")
    c.add_argument("--skip-bad", action="store_true")
    train_args(p)
    evaluate_args(p)
    common(p)
    p.set_defaults(func=_cmd_run)
