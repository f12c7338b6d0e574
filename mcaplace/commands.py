"""Subcommands of the algorithm stages (train, match, evaluate, run, demo)."""

from __future__ import annotations

from pathlib import Path


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise SystemExit(f"mcaplace: error: --scales takes comma-separated segment counts, got {text!r}") from None
    return values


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
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--jobs", type=int, default=1, help="processes for SVM training (0 = all cores)")
    g.add_argument("--no-cache", action="store_true", help="do not read or write feature caches")


def train_options(args):
    from mcaplace.stages.train import TrainOptions

    return TrainOptions(features=args.features, pca_components=args.pca_components, scales=args.scales,
                        finest=args.finest, ratio=args.ratio, levels=args.levels, segment_by=args.segment_by,
                        negatives=args.negatives, exclude_neighbours=not args.include_neighbours, folds=args.folds,
                        grid=args.grid, seed=args.seed, jobs=args.jobs, topic=getattr(args, "topic", None),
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

    p = sub.add_parser("demo", help="run the whole pipeline on the bundled Nordland sample")
    common(p)
    p.set_defaults(func=_not_built("demo"))


def _not_built(name):
    def run(args) -> int:
        print(f"mcaplace {name}: not built yet")
        return 0

    return run
