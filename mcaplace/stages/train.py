"""`mcaplace train`: a reference recording -> a model (one RBF SVM per reference segment and scale).

The recogniser configuration (`--config`, `mcaplace.confs.RECOGNISERS`) gives every training setting that
the options leave unset (`mcaplace.recognisers.from_options`); the configuration used is recorded in
the model (`params`, read back typed as `PlaceModel.recogniser`), and `match` follows it. The training itself is `mcaplace.api.PlaceRecognizer`'s: this stage reads the recording
and writes the model file.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from mcaplace.api import PlaceRecognizer, descriptor_conf
from mcaplace.errors import McaplaceError
from mcaplace.features import get_conf
from mcaplace.io import atomic_output, check_output, public, source_frames
from mcaplace.outputs.modelfile import shown_places, write_model
from mcaplace.options import TrainOptions
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.segmentation import SegmentationError
from mcaplace.outputs.reference_frames import ReferenceFrames
from mcaplace.traverse import Traverse, given_descriptors, load_traverse, open_traverse

logger = logging.getLogger(__name__)


def main(reference: str | os.PathLike, output: str | os.PathLike, opts: TrainOptions | None = None,
         mapper=None) -> PlaceModel:
    opts = opts or TrainOptions()
    reference, output = Path(reference), Path(output)
    try:
        conf = get_conf(opts.features, pca_components=opts.pca_components)
    except KeyError as exc:
        raise McaplaceError(None, str(exc.args[0])) from None
    table = opts.descriptors_for(reference)
    check_output(output, opts.overwrite, [reference, table])
    if opts.given_descriptors:  # made elsewhere: they take the place of the features' descriptor
        traverse = open_traverse(reference, opts.topic, opts.time, opts.gps_topic, opts.odometry_topic)
        descriptors, name = given_descriptors(traverse, opts, reference)
        conf = descriptor_conf(conf, descriptors, name)
        traverse = Traverse(**vars(traverse), descriptors=descriptors)
    else:
        traverse = load_traverse(reference, conf, opts.topic, cache=opts.cache, cache_dir=opts.cache_dir,
                                 clock=opts.time, gps_topic=opts.gps_topic, odometry_topic=opts.odometry_topic)
    info = {"name": traverse.name, "content_hash": traverse.content_hash, "path": str(public(reference)),
            "image_topic": traverse.image_topic, "position_frame": traverse.position_frame,
            "sources": traverse.sources, "source_frames": source_frames.encode(traverse.source_index)}
    try:
        model = PlaceRecognizer.from_options(opts).fit_descriptors(
            traverse.descriptors, conf, traverse.times, traverse.distances, traverse.positions,
            traverse.position_kind, info, mapper).model
    except SegmentationError as exc:
        raise McaplaceError(reference, str(exc)) from None
    # Pictures of the places a viewer shows (a second read of the recording, of MODEL_PLACES frames at most).
    images = ReferenceFrames(reference, traverse.content_hash, traverse.image_topic,
                             set(shown_places(len(traverse.times)).tolist()))
    with atomic_output(output, opts.overwrite, inputs=[reference, table]) as tmp:
        write_model(tmp, model, images)
    rows = model.svm_summary()
    for row in rows:
        logger.info("scale %d (segments of %g frames): %s, %d support vectors", row["segments"],
                    row["frames_per_segment"], "fixed C and gamma, no cross-validation" if row["mean_cv_accuracy"] < 0
                    else f"mean CV accuracy {row['mean_cv_accuracy']:.3f}", row["support_vectors"])
        if row["trivial"]:
            what = ("never fire for their own segment's frames (cross-validation chose a constant \"not this "
                    "place\")" if model.by_sign else "do not rank their own segment's frames above their negatives")
            rest = ("through other scales and the feature distances" if len(rows) > 1
                    else "by the feature distances alone") if not model.by_sign else "through other scales"
            logger.warning("scale %d: %d of %d SVMs are trivial: they %s; those places can only be recognised %s",
                           row["segments"], row["trivial"], row["svms"], what, rest)
    return model
