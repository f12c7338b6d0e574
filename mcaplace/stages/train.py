"""`mcaplace train`: a reference recording -> a model (one RBF SVM per reference segment and scale).

The recogniser configuration (`--config`, `mcaplace.confs.RECOGNISERS`) gives every training setting that
the options leave unset; the settings actually used are recorded in the model (`params`), and `match`
follows them.
"""

from __future__ import annotations

import copy
import logging
import os
from pathlib import Path

import numpy as np

from mcaplace.confs import RECOGNISERS
from mcaplace.determinism import blas_one_thread
from mcaplace.errors import McaplaceError
from mcaplace.features import FeatureModel, get_conf
from mcaplace.io import atomic_output, check_output, public
from mcaplace.io.modelfile import write_model
from mcaplace.options import TrainOptions, cores
from mcaplace.parallel import process_map
from mcaplace.progress import work_bar
from mcaplace.recognition import smo
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.segmentation import SegmentationError, counts_for_sizes, ladder, segment_bounds
from mcaplace.recognition.svm_array import GRIDS, SVMArray, train_segment_svm, training_set
from mcaplace.stages.features import Traverse, load_traverse

logger = logging.getLogger("mcaplace")


def settings(opts: TrainOptions) -> dict:
    """The training settings: the configuration's, overridden by every option that is set."""
    conf = copy.deepcopy(RECOGNISERS[opts.config])
    svm = conf["svm"]
    grid = opts.grid or svm["grid"]
    out = {"config": opts.config, "segment_by": opts.segment_by, "seed": opts.seed, "folds": opts.folds,
           "grid": grid, "firing": opts.firing or svm["firing"], "include_neighbours": opts.include_neighbours,
           "negatives": svm["negatives"] if opts.negatives is None else opts.negatives,
           "exclusion": 0 if opts.include_neighbours else svm["exclusion"], "query_cut": conf["query_cut"],
           "decide": conf["decide"], "in_segment": conf["in_segment"]}
    if grid == "fixed":
        out["C"], out["gamma"] = svm.get("C", 1.0), svm.get("gamma", 2.0 ** -5)
    if "sequence" in conf:
        out["sequence"] = {**conf["sequence"], **({"length": opts.sequence_length} if opts.sequence_length else {})}
    if opts.scales is None and opts.finest is None and opts.segment_sizes is None:
        out.update(conf["scales"])  # counts or sizes
    elif opts.segment_sizes is not None:
        out["sizes"] = list(opts.segment_sizes)
    return out


def resolve_scales(opts: TrainOptions, params: dict, traverse: Traverse) -> list[int]:
    """Segments per traverse at each scale, coarse to fine: given, from a ladder, or from segment sizes."""
    n = len(traverse.times)
    if opts.finest is not None:
        return ladder(n, opts.finest, opts.ratio, opts.levels)
    if opts.scales is not None:
        return sorted(opts.scales)
    if "sizes" in params:
        # The configuration's sizes are frames per segment on average, whatever --segment-by; a user's
        # --segment-sizes are in --segment-by's unit.
        return counts_for_sizes(params["sizes"], n, params["segment_by"], traverse.times, traverse.distances,
                                in_frames=opts.segment_sizes is None)
    return sorted(params["counts"])


def reference_bounds(traverse: Traverse, scales: list[int], segment_by: str, drop_empty: bool = False) -> list[np.ndarray]:
    """Each scale's segment bounds; with `drop_empty` (segments of a size) a segment the traverse jumped over
    is left out, and equal scales are kept once."""
    try:
        bounds = [segment_bounds(S, len(traverse.times), segment_by, traverse.times, traverse.distances, drop_empty)
                  for S in scales]
    except SegmentationError as exc:
        raise McaplaceError(traverse.path, str(exc)) from None
    unique = {len(b): b for b in bounds}
    return [unique[k] for k in sorted(unique)]


def _check_scales(path: Path, scales: list[int], bounds: list[np.ndarray], params: dict) -> None:
    negatives = None if params["negatives"] == "all" else params["negatives"]
    for S, b in zip(scales, bounds):
        available = S - 3 if not params["include_neighbours"] else S - 1
        if negatives is not None and S >= negatives + 1 and available < negatives:
            logger.info("scale %d: fewer than %d segments besides each segment and its neighbours; "
                        "segments near the middle get %d negatives", S, negatives, max(available, 1))
        if S < 2:
            raise McaplaceError(path, f"scale {S}: an SVM needs at least one other segment for its negatives")
        if negatives is not None and S < negatives + 1:
            logger.warning("scale %d has fewer segments than N + 1 = %d: each SVM takes all the others as "
                           "negatives", S, negatives + 1)
        smallest = int(np.diff(b).min())
        if params["grid"] != "fixed" and smallest < 2:  # cross-validation needs 2 frames of each class
            raise McaplaceError(path, f"scale {S}: a segment of {smallest} frame(s); cross-validating an SVM needs "
                                      "at least 2 (use fewer segments, or --grid fixed)")


_WORKER_X: np.ndarray | None = None


def _init_worker(X: np.ndarray) -> None:
    global _WORKER_X, _WORKER_BLAS
    _WORKER_X = X
    _WORKER_BLAS = blas_one_thread()  # for the worker's life: one limit, not one per SVM
    _WORKER_BLAS.__enter__()


_WORKER_BLAS = None


def fit_svm(X: np.ndarray, task):
    """One SVM fit: a task of its own (in a process pool, or on a Dask cluster)."""
    scale_index, S, bounds, segment, kw = task
    return scale_index, segment, train_segment_svm(X, bounds, segment, scale_id=S, **kw)


def _fit_one(task):
    return fit_svm(_WORKER_X, task)


def fit_arrays(X: np.ndarray, scales: list[int], bounds: list[np.ndarray], opts: TrainOptions, params: dict,
               mapper=None) -> list[SVMArray]:
    """Train every SVM of every scale. `mapper(fn, X, tasks)`, when given, runs `fn(X, task)` for each task
    elsewhere (e.g. as Dask tasks) and returns the results in order; else --jobs processes run them here."""
    Cs, gammas = ([params["C"]], [params["gamma"]]) if params["grid"] == "fixed" else GRIDS[params["grid"]]
    negatives = None if params["negatives"] == "all" else params["negatives"]
    kw = dict(n_negatives=negatives, Cs=Cs, gammas=gammas, folds=params["folds"], seed=params["seed"],
              exclude_neighbours=not params["include_neighbours"], threads=max(1, opts.threads),
              exclusion=params["exclusion"])
    tasks = [(si, S, b, i, kw) for si, (S, b) in enumerate(zip(scales, bounds)) for i in range(S)]
    results: dict[tuple[int, int], object] = {}
    if mapper is not None:
        for si, i, svm in mapper(fit_svm, X, tasks):
            results[si, i] = svm
        return _stack(scales, bounds, results)
    # The bar counts training frames, not SVMs: a coarse scale's SVM is many times a fine one's work.
    sizes = [len(training_set(b, i, negatives, params["seed"], S, kw["exclude_neighbours"], kw["exclusion"])[0])
             for _, S, b, i, _ in tasks]
    jobs = cores() if opts.jobs == 0 else opts.jobs
    if jobs == 1:
        global _WORKER_X
        _WORKER_X = X
        fits = _in_process(tasks)
    else:
        # Many small fits (exemplar SVMs): hand them out in chunks, so that the pool's traffic stays small.
        fits = process_map(_fit_one, tasks, jobs, initializer=_init_worker, initargs=(X,),
                           chunksize=max(1, min(64, len(tasks) // (8 * jobs))))
    with work_bar("train SVMs", sum(sizes), "frame") as bar:
        for (si, i, svm), size in zip(fits, sizes):
            results[si, i] = svm
            bar.update(size)
    return _stack(scales, bounds, results)


def _in_process(tasks):
    with blas_one_thread():
        yield from map(_fit_one, tasks)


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
    params = settings(opts)
    traverse = load_traverse(reference, conf, opts.topic, cache=opts.cache, cache_dir=opts.cache_dir)
    n = len(traverse.times)
    try:
        scales = resolve_scales(opts, params, traverse)
    except SegmentationError as exc:
        raise McaplaceError(reference, str(exc)) from None
    bounds = reference_bounds(traverse, scales, params["segment_by"], drop_empty="sizes" in params)
    scales = [len(b) - 1 for b in bounds]
    _check_scales(reference, scales, bounds, params)
    features = FeatureModel(conf, seed=opts.seed).fit(traverse.descriptors)
    X = features.transform(traverse.descriptors)
    logger.info("%s: %d frames, %d features (%s), %s recogniser, scales %s by %s", reference.name, n, X.shape[1],
                conf["name"], opts.config, ",".join(map(str, scales)), params["segment_by"])
    arrays = fit_arrays(X, scales, bounds, opts, params, mapper)
    params.update(scales=scales, features=conf["name"], solver=smo.NAME)
    model = PlaceModel(conf, params, {"name": traverse.name, "content_hash": traverse.content_hash, "frames": n,
                                      "path": str(public(reference)), "image_topic": traverse.image_topic,
                                      "position_kind": traverse.position_kind,
                                      "position_frame": traverse.position_frame},
                       features, arrays, traverse.times, traverse.distances, X, traverse.positions)
    with atomic_output(output, opts.overwrite, inputs=[reference]) as tmp:
        write_model(tmp, model)
    for row in model.svm_summary():
        logger.info("scale %d: %s, %d support vectors", row["segments"],
                    "fixed C and gamma" if row["mean_cv_accuracy"] < 0 else f"mean CV accuracy {row['mean_cv_accuracy']:.3f}",
                    row["support_vectors"])
        if row["trivial"]:
            what = ("never fire for their own segment's frames (cross-validation chose a constant \"not this "
                    "place\")" if model.by_sign else "do not rank their own segment's frames above their negatives")
            logger.warning("scale %d: %d of %d SVMs are trivial: they %s; those places can only be recognised "
                           "through other scales", row["segments"], row["trivial"], row["svms"], what)
    return model
