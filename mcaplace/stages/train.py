"""`mcaplace train`: a reference recording -> a model (one RBF SVM per reference segment and scale)."""

from __future__ import annotations

import logging
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mcaplace import smo
from mcaplace.errors import McaplaceError
from mcaplace.features import FeatureModel, get_conf
from mcaplace.io import atomic_output, check_output, public
from mcaplace.io.modelfile import write_model
from mcaplace.model import PlaceModel
from mcaplace.options import TrainOptions, cores
from mcaplace.parallel import process_map
from mcaplace.progress import work_bar
from mcaplace.segmentation import SegmentationError, ladder, segment_bounds
from mcaplace.stages.features import Traverse, load_traverse
from mcaplace.svm_array import GRIDS, SVMArray, train_segment_svm, training_set

logger = logging.getLogger("mcaplace")

DEFAULT_SCALES = (15, 40, 85)


def resolve_scales(opts: TrainOptions, n_frames: int) -> list[int]:
    if opts.finest is not None:
        return ladder(n_frames, opts.finest, opts.ratio, opts.levels)
    return sorted(opts.scales or DEFAULT_SCALES)


def reference_bounds(traverse: Traverse, scales: list[int], segment_by: str) -> list[np.ndarray]:
    try:
        return [segment_bounds(S, len(traverse.times), segment_by, traverse.times, traverse.distances)
                for S in scales]
    except SegmentationError as exc:
        raise McaplaceError(traverse.path, str(exc)) from None


def _check_scales(path: Path, scales: list[int], bounds: list[np.ndarray], negatives: int | None,
                  exclude_neighbours: bool) -> None:
    for S, b in zip(scales, bounds):
        available = S - 3 if exclude_neighbours else S - 1
        if negatives is not None and S >= negatives + 1 and available < negatives:
            logger.info("scale %d: fewer than %d segments besides each segment and its neighbours; "
                        "segments near the middle get %d negatives", S, negatives, max(available, 1))
        need = 2 if negatives is None else negatives + 1
        if S < need:
            raise McaplaceError(path, f"scale {S} has fewer segments than N + 1 = {need} (lower --negatives or use more segments)")
        smallest = int(np.diff(b).min())
        if smallest < 2:
            raise McaplaceError(path, f"scale {S}: a segment of {smallest} frame(s); an SVM needs at least 2 (use fewer segments)")


_WORKER_X: np.ndarray | None = None


def _init_worker(X: np.ndarray) -> None:
    global _WORKER_X
    _WORKER_X = X


def fit_svm(X: np.ndarray, task):
    """One SVM fit: a task of its own (in a process pool, or on a Dask cluster)."""
    scale_index, S, bounds, segment, kw = task
    return scale_index, segment, train_segment_svm(X, bounds, segment, scale_id=S, **kw)


def _fit_one(task):
    return fit_svm(_WORKER_X, task)


def fit_arrays(X: np.ndarray, scales: list[int], bounds: list[np.ndarray], opts: TrainOptions,
               mapper=None) -> list[SVMArray]:
    """Train every SVM of every scale. `mapper(fn, X, tasks)`, when given, runs `fn(X, task)` for each task
    elsewhere (e.g. as Dask tasks) and returns the results in order; else --jobs processes run them here."""
    Cs, gammas = GRIDS[opts.grid]
    kw = dict(n_negatives=opts.negatives, Cs=Cs, gammas=gammas, folds=opts.folds, seed=opts.seed,
              exclude_neighbours=not opts.include_neighbours, threads=max(1, opts.threads))
    tasks = [(si, S, b, i, kw) for si, (S, b) in enumerate(zip(scales, bounds)) for i in range(S)]
    results: dict[tuple[int, int], object] = {}
    if mapper is not None:
        for si, i, svm in mapper(fit_svm, X, tasks):
            results[si, i] = svm
        return _stack(scales, bounds, results)
    # The bar counts training frames, not SVMs: a coarse scale's SVM is many times a fine one's work.
    sizes = [len(training_set(b, i, opts.negatives, opts.seed, S, not opts.include_neighbours)[0])
             for _, S, b, i, _ in tasks]
    jobs = cores() if opts.jobs == 0 else opts.jobs
    if jobs == 1:
        _init_worker(X)
        fits = map(_fit_one, tasks)
    else:
        fits = process_map(_fit_one, tasks, jobs, initializer=_init_worker, initargs=(X,))
    with work_bar("train SVMs", sum(sizes), "frame") as bar:
        for (si, i, svm), size in zip(fits, sizes):
            results[si, i] = svm
            bar.update(size)
    return _stack(scales, bounds, results)


def _stack(scales, bounds, results) -> list[SVMArray]:
    return [SVMArray.stack(b, [results[si, i] for i in range(S)]) for si, (S, b) in enumerate(zip(scales, bounds))]


def main(reference: str | os.PathLike, output: str | os.PathLike, opts: TrainOptions | None = None,
         mapper=None) -> PlaceModel:
    opts = opts or TrainOptions()
    reference, output = Path(reference), Path(output)
    try:
        conf = get_conf(opts.features, pca_components=opts.pca_components)
    except KeyError as exc:
        raise McaplaceError(None, str(exc.args[0])) from None
    check_output(output, opts.overwrite, [reference])
    traverse = load_traverse(reference, conf, opts.topic, cache=opts.cache, cache_dir=opts.cache_dir)
    n = len(traverse.times)
    try:
        scales = resolve_scales(opts, n)
    except SegmentationError as exc:
        raise McaplaceError(reference, str(exc)) from None
    bounds = reference_bounds(traverse, scales, opts.segment_by)
    _check_scales(reference, scales, bounds, opts.negatives, not opts.include_neighbours)
    features = FeatureModel(conf, seed=opts.seed).fit(traverse.descriptors)
    X = features.transform(traverse.descriptors)
    logger.info("%s: %d frames, %d features (%s), scales %s by %s", reference.name, n, X.shape[1], conf["name"],
                ",".join(map(str, scales)), opts.segment_by)
    arrays = fit_arrays(X, scales, bounds, opts, mapper)
    params = {k: v for k, v in asdict(opts).items() if k not in ("overwrite", "jobs", "threads", "cache", "cache_dir", "topic")}
    params.update(scales=scales, features=conf["name"], solver=smo.NAME)
    model = PlaceModel(conf, params, {"name": traverse.name, "content_hash": traverse.content_hash, "frames": n,
                                      "path": str(public(reference)), "image_topic": traverse.image_topic,
                                      "position_kind": traverse.position_kind,
                                      "position_frame": traverse.position_frame},
                       features, arrays, traverse.times, traverse.distances, X, traverse.positions)
    with atomic_output(output, opts.overwrite, inputs=[reference]) as tmp:
        write_model(tmp, model)
    for row in model.svm_summary():
        logger.info("scale %d: mean CV accuracy %.3f, %d support vectors", row["segments"], row["mean_cv_accuracy"],
                    row["support_vectors"])
        if row["trivial"]:
            logger.warning("scale %d: %d of %d SVMs are trivial: they never fire for their own segment's frames "
                           "(cross-validation chose a constant \"not this place\"); those places can only be "
                           "recognised through other scales", row["segments"], row["trivial"], row["svms"])
    return model
