"""Training the model of a reference traverse: the recogniser's configuration from the options, the scales,
every SVM of every scale (in worker processes, or on a Dask cluster through a mapper), the hypothesis
filter's statistics and index. Arrays in, a PlaceModel out: what `mcaplace.api.PlaceRecognizer.fit` and the
`train` stage run."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from mcaplace.confs import RECOGNISERS
from mcaplace.determinism import blas_one_thread
from mcaplace.featureconf import FeaturesConf
from mcaplace.features import FeatureModel
from mcaplace.options import TrainOptions
from mcaplace.parallel import cores, keep_freed_memory, process_map
from mcaplace.progress import work_bar
from mcaplace.recognisers import Recogniser, Scales, SVMConf, from_options, to_params
from mcaplace.recognition import smo
from mcaplace.recognition.model import PlaceModel, ReferenceInfo
from mcaplace.recognition.segmentation import SegmentationError, counts_for_sizes, ladder, segment_bounds
from mcaplace.recognition.svm_array import GRIDS, SVMArray, train_segment_svm

logger = logging.getLogger(__name__)


def settings(opts: TrainOptions) -> Recogniser:
    """The recogniser configuration: the named one (`--config`), with every option that is set."""
    recogniser = from_options(RECOGNISERS[opts.config], opts)
    if opts.scales is not None:
        recogniser = dataclasses.replace(recogniser, scales=Scales(counts=tuple(sorted(opts.scales))))
    return recogniser


def resolve_scales(opts: TrainOptions, recogniser: Recogniser, times, distances) -> list[int]:
    """Segments per traverse at each scale, coarse to fine: given, from a ladder, or from segment sizes."""
    n = len(times)
    if opts.finest is not None:
        return ladder(n, opts.finest, opts.ratio, opts.levels)
    if recogniser.scales.sizes:
        # The configuration's sizes are frames per segment on average, whatever --segment-by; a user's
        # --segment-sizes are in --segment-by's unit.
        return counts_for_sizes(list(recogniser.scales.sizes), n, opts.segment_by, times, distances,
                                in_frames=opts.segment_sizes is None)
    return sorted(recogniser.scales.counts)


def _check_scales(scales: list[int], bounds: list[np.ndarray], svm: SVMConf, include_neighbours: bool) -> None:
    negatives = None if svm.negatives == "all" else svm.negatives
    for S, b in zip(scales, bounds):
        available = S - 3 if not include_neighbours else S - 1
        if negatives is not None and S >= negatives + 1 and available < negatives:
            logger.info("scale %d: fewer than %d segments besides each segment and its neighbours; "
                        "segments near the middle get %d negatives", S, negatives, max(available, 1))
        if S < 2:
            raise SegmentationError(f"scale {S}: an SVM needs at least one other segment for its negatives")
        if negatives is not None and S < negatives + 1:
            logger.warning("scale %d has fewer segments than N + 1 = %d: each SVM takes all the others as "
                           "negatives", S, negatives + 1)
        if svm.grid != "fixed" and int(np.diff(b).min()) < 2:  # cross-validation needs 2 of each class
            raise SegmentationError(f"scale {S}: a segment of {int(np.diff(b).min())} frame(s); cross-validating "
                                    "an SVM needs at least 2 (use fewer segments, or --grid fixed)")


_WORKER_X: np.ndarray | None = None
_WORKER_BLAS = None


def _init_worker(X: np.ndarray) -> None:
    global _WORKER_X, _WORKER_BLAS
    _WORKER_X = X
    _WORKER_BLAS = blas_one_thread()  # for the worker's life: one limit, not one per SVM
    _WORKER_BLAS.__enter__()
    keep_freed_memory()


def fit_svm(X: np.ndarray, task):
    """One SVM fit: a task of its own (in a process pool, or on a Dask cluster)."""
    scale_index, S, bounds, segment, kw = task
    return scale_index, segment, train_segment_svm(X, bounds, segment, scale_id=S, **kw)


def _fit_one(task):
    return fit_svm(_WORKER_X, task)


def _in_process(X: np.ndarray, tasks):
    """The fits in this process, X handed to each (no module state: nothing of a fit outlives it)."""
    with blas_one_thread():
        for task in tasks:
            yield fit_svm(X, task)


def fit_arrays(X: np.ndarray, scales: list[int], bounds: list[np.ndarray], opts: TrainOptions, svm: SVMConf,
               mapper=None) -> list[SVMArray]:
    """Train every SVM of every scale. `mapper(fn, X, tasks)`, when given, runs `fn(X, task)` for each task
    elsewhere (e.g. as Dask tasks) and returns the results in order; else --jobs processes run them here."""
    Cs, gammas = ([svm.C], [svm.gamma]) if svm.grid == "fixed" else GRIDS[svm.grid]
    negatives = None if svm.negatives == "all" else svm.negatives
    jobs = cores() if opts.jobs == 0 else opts.jobs
    threads = opts.threads or max(1, cores() // jobs)
    kw = dict(n_negatives=negatives, Cs=Cs, gammas=gammas, folds=opts.folds, seed=opts.seed,
              exclude_neighbours=not opts.include_neighbours, threads=threads, exclusion=svm.exclusion,
              share=svm.share)
    tasks = [(si, S, b, i, kw) for si, (S, b) in enumerate(zip(scales, bounds)) for i in range(S)]
    results: dict[tuple[int, int], object] = {}
    if not smo.compiled():
        logger.info("compiling the SVM solver for this machine (once; about 20 s, then cached)")
        smo.ensure_compiled()
    if mapper is not None:
        for si, i, svm in mapper(fit_svm, X, tasks):
            results[si, i] = svm
    else:
        if jobs == 1:
            fits = _in_process(X, tasks)
        else:
            # Many small fits (exemplar SVMs): hand them out in chunks, so that the pool's traffic stays small.
            fits = process_map(_fit_one, tasks, jobs, initializer=_init_worker, initargs=(X,),
                               chunksize=max(1, min(64, len(tasks) // (8 * jobs))))
        with work_bar("train SVMs", len(tasks), "SVM") as bar:
            for si, i, svm in fits:
                results[si, i] = svm
                bar.update(1)
    return [SVMArray.stack(b, [results[si, i] for i in range(S)]) for si, (S, b) in enumerate(zip(scales, bounds))]


def train_model(descriptors: np.ndarray, conf: FeaturesConf, opts: TrainOptions, times: np.ndarray, distances=None,
                positions=None, position_kind: str | None = None, reference: dict | None = None, recorded: dict | None = None,
                mapper=None) -> PlaceModel:
    """The model of a reference traverse: its descriptors made by `conf`, its frame times (ns), distances (m)
    and positions where known, trained as `opts` say; `recorded` is what the model records of the options
    that decide it, `mapper` runs the SVM fits elsewhere (fit_arrays)."""
    recorded = recorded or {}
    n = len(descriptors)
    distances = None if distances is None else np.asarray(distances, np.float64)
    recogniser = settings(opts)
    scales = resolve_scales(opts, recogniser, times, distances)
    by = opts.segment_by
    by_size = bool(recogniser.scales.sizes) and opts.finest is None
    bounds = [segment_bounds(S, n, by, times, distances, drop_empty=by_size) for S in scales]
    bounds = sorted({len(b): b for b in bounds}.values(), key=len)  # equal scales once
    scales = [len(b) - 1 for b in bounds]
    if opts.finest is not None:  # a ladder is known once the reference is
        recogniser = dataclasses.replace(recogniser, scales=Scales(counts=tuple(scales)))
    _check_scales(scales, bounds, recogniser.svm, opts.include_neighbours)
    features = FeatureModel(conf, seed=opts.seed).fit(descriptors)
    X = features.transform(descriptors)
    info = ReferenceInfo.from_dict({"frames": n, "position_kind": position_kind, **(reference or {})})
    per = [f"{n / S:.3g}" for S in scales]
    logger.info("%s: %d frames, %d features (%s), %s recogniser: %s segments (cut by %s) of %s %s", info.name, n,
                X.shape[1], conf.name, opts.config, ", ".join(map(str, scales)), by,
                ", ".join(per), "frame each: one SVM per reference frame" if per == ["1"] else "frames each")
    arrays = fit_arrays(X, scales, bounds, opts, recogniser.svm, mapper)
    statistics = index = None
    if getattr(recogniser, "decide", "") == "hypotheses":
        # What the hypothesis filter reads of the model: each SVM's statistics, and the candidate index.
        from mcaplace.recognition.candidates import CandidateIndex
        from mcaplace.recognition.evidence import svm_statistics

        with blas_one_thread():
            statistics = [svm_statistics(a, X, opts.seed, recogniser.svm.exclusion, recogniser.svm.share)
                          for a in arrays]
        index = CandidateIndex.build(X, opts.seed).to_arrays()
    # The model's record: the recogniser (flat, as every version wrote it), how it was trained, and
    # every option that decides the model.
    params = {"config": opts.config, "segment_by": by, "seed": opts.seed, "folds": opts.folds,
              "include_neighbours": opts.include_neighbours, **to_params(recogniser),
              "scales": scales, "features": conf.name, "solver": smo.NAME,
              "options": {k: list(v) if isinstance(v, tuple) else v for k, v in recorded.items()}}
    return PlaceModel(conf, params, info, features, arrays, times, distances, X,
                      None if positions is None else np.asarray(positions, np.float64), statistics, index)
