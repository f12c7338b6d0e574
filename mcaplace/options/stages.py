"""The stages' options, declared once each: convert, train, match, live, evaluate and batch (and the parts
they share: topics, a recording's inputs, the recogniser's choice)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcaplace.confs import FEATURES, RECOGNISERS
from mcaplace.io.store import is_url
from mcaplace.options.kinds import (BOOL, COMPONENTS, FLOAT, INT, NEGATIVES, PATH, RATE, SCALES, SIZES, Options, OptionError,
                                    opt)


def _no_duplicates(scales) -> str | None:
    if len(set(scales)) != len(scales):
        return f"a scale is given twice: {','.join(map(str, scales))}"
    return None


def _components_check(value) -> str | None:
    if isinstance(value, float) and not 0 < value < 1:
        return f"a variance fraction must be between 0 and 1 (exclusive), got {value}"
    if isinstance(value, int) and value < 1:
        return f"a number of components must be at least 1, got {value}"
    return None


def _negatives_check(value) -> str | None:
    if isinstance(value, str):
        return None if value == "all" else f"a number or \"all\", got {value!r}"
    return None if value >= 1 else f"must be at least 1 or \"all\", got {value}"


def _topic():
    return opt(None, "image topic of an MCAP input (needed when it has several)", metavar="TOPIC", manifest=True)


def _gps_topic():
    return opt(None, "the GPS channel (foxglove.LocationFix, NavSatFix) positions and distances come from "
                     "(default: the first)", metavar="TOPIC")


def _odometry_topic():
    return opt(None, "the odometry channel (PoseInFrame, Odometry, PoseStamped) positions and distances come from "
                     "(default: the first, where there is no GPS)", metavar="TOPIC")


def _clock():
    return opt(None, "frame and position times of an MCAP input: log (when each message was recorded; the "
                     "default) or header (its header.stamp, as the sensor stamped it); a converted recording "
                     "keeps convert's choice", choices=("log", "header"))


def _cache():
    return opt(True, "do not read or write feature caches (on: the cache is used)", BOOL, manifest=False)


def _cache_dir():
    return opt(None, "folder for feature caches (default: beside the recording, else the user cache folder)",
               PATH, manifest=False)


def _descriptors():
    return opt(None, "descriptors made elsewhere (NetVLAD, CosPlace, DINOv2, ...) in place of the features' own: a "
                     "Parquet or Arrow table, one row per frame keyed by frame_index or time_ns, one list column "
                     "(PCA and scaling are --features'); {stem} in the path is the recording's name, which gives "
                     "run and batch one table per recording (tables/{stem}.parquet)", PATH)


def _descriptor_topic():
    return opt(None, "descriptors made elsewhere, from a channel of the recording: one message per frame (JSON, ROS 2 "
                     "or protobuf) with an array of numbers, matched to its frame by its header stamp or log time",
               metavar="TOPIC")


def _descriptor_column():
    return opt(None, "the descriptor column of --descriptors, or field of --descriptor-topic (default: the only "
                     "list of numbers)", metavar="NAME")


STEM = "{stem}"


def stem_of(source: str | os.PathLike) -> str:
    """A recording's name as {stem} in descriptor paths: its file name without the extension (a folder's:
    its name)."""
    source = Path(source)
    return source.name if source.is_dir() or not source.suffix else source.stem


def shared_table_problem(pattern: str | os.PathLike | None, what: str) -> str | None:
    """Why a descriptor table path cannot serve the several recordings `what` reads (None: it can)."""
    if pattern is None or STEM in str(pattern):
        return None
    return (f"{what} reads several recordings: put {STEM} in the path (e.g. tables/{STEM}.parquet), which "
            "becomes each recording's name")


def table_for(pattern: str | os.PathLike | None, source: str | os.PathLike) -> Path | str | None:
    """The descriptor table `pattern` names for the recording `source` ({stem} replaced by its name; a
    store's URL stays one)."""
    if pattern is None:
        return None
    table = str(pattern).replace(STEM, stem_of(source))
    return table if is_url(table) else Path(table)


def _fps():
    # A frame a day to a million a second: beyond, frame times either overflow or coincide.
    return opt(None, "frame rate of inputs without times (image folders default to 1)", FLOAT, minimum=1e-5,
               maximum=1e6, metavar="F")


def _max_frames(manifest: bool = True):
    return opt(None, "stop after N frames", INT, minimum=1, manifest=manifest)


def _motion():
    return opt(None, "place filter: what moves the place from one query frame to the next: distance (odometry or GPS "
                     "on both traverses), time (the time elapsed), frames (the images' own change) or auto (distance "
                     "where both traverses have it, else frames); default: the model's (auto)",
               choices=("auto", "distance", "time", "frames"))


def _reference(what: str = "the side-by-side match image (checked against the model's content hash)"):
    return opt(None, f"the reference recording, for {what}", PATH, manifest=False)


def _overwrite():
    return opt(False, "replace an existing output", BOOL, manifest=False)


# -- the stages' options -------------------------------------------------------------------------------------
@dataclass
class Topics(Options):
    """Which channels of an MCAP input are the camera, the GPS and the odometry, and by which clock."""

    topic: str | None = _topic()
    gps_topic: str | None = _gps_topic()
    odometry_topic: str | None = _odometry_topic()
    time: str | None = _clock()


@dataclass
class ConvertOptions(Topics):
    fps: float | None = _fps()
    start_time: str | None = opt(None, "time of frame 0 with --fps: ISO 8601 or integer ns (default 0)",
                                 metavar="T", manifest=False)
    timestamps: Path | None = opt(None, "CSV: `file` or `frame_index`, and `time` (s) or `time_ns`", PATH,
                                  manifest=False)
    every: int = opt(1, "keep every Nth source frame", INT, minimum=1)
    max_frames: int | None = _max_frames()
    name: str | None = opt(None, "route / traverse name (default: the source's name)", manifest=False)
    odometry: Path | None = opt(None, "CSV: time or frame index, x, y[, z][, yaw | qx, qy, qz, qw]", PATH)
    gps: Path | None = opt(None, "CSV: time or frame index, latitude, longitude[, altitude]", PATH)
    jpeg_quality: int = opt(90, "JPEG quality of video frames", INT, minimum=0, maximum=100, manifest=False)
    lossless: bool = opt(False, "store video frames as PNG", BOOL, manifest=False)
    skip_bad: bool = opt(False, "skip unreadable images and report how many", BOOL)
    overwrite: bool = _overwrite()


FROM_CONFIG = "; default: the --config's"


@dataclass
class RecordingInput(Topics):
    """How a stage reads its recording (train's reference, match's query): topics, clock, descriptors, cache."""

    descriptors: Path | None = _descriptors()
    descriptor_topic: str | None = _descriptor_topic()
    descriptor_column: str | None = _descriptor_column()
    cache: bool = _cache()
    cache_dir: Path | None = _cache_dir()
    overwrite: bool = _overwrite()

    def validate(self) -> None:
        if self.descriptors is not None and self.descriptor_topic is not None:
            raise OptionError("descriptor_topic", "give the descriptors from a table (--descriptors) or from a channel "
                                                  "(--descriptor-topic), not both")

    @property
    def given_descriptors(self) -> bool:
        """True when descriptors made elsewhere take the place of the features' own."""
        return self.descriptors is not None or self.descriptor_topic is not None

    def descriptors_for(self, source: str | os.PathLike) -> Path | str | None:
        """The descriptor table of the recording `source` ({stem} in the path replaced by its name; a
        store's URL stays one)."""
        return table_for(self.descriptors, source)


@dataclass
class TrainOptions(RecordingInput):
    config: str = opt("default", "recogniser: default (the best one measured, see docs/recognisers.md) or paper (the "
                                 "paper's method as published)", choices=tuple(RECOGNISERS))
    features: str = opt("pca", "descriptor configuration", choices=tuple(FEATURES))
    pca_components: int | float | None = opt(
        None, "PCA components, or the variance fraction to keep (e.g. 0.9); default: the configuration's",
        COMPONENTS, check=_components_check)
    scales: tuple[int, ...] | None = opt(None, "segments per traverse at each scale (paper: 15,40,85)" + FROM_CONFIG,
                                         SCALES, minimum=1, check=_no_duplicates)
    segment_sizes: tuple[float, ...] | None = opt(
        None, "frames (or seconds, or metres, with --segment-by) per segment at each scale (default 1: an exemplar SVM per frame); "
              "a longer route gets more segments, not longer ones" + FROM_CONFIG, SIZES, above=0, check=_no_duplicates)
    finest: float | None = opt(None, "scale ladder instead of --scales: finest segment size in frames", FLOAT,
                               minimum=1)
    ratio: float | None = opt(None, "scale ladder: ratio between consecutive scales, e.g. 1.414", FLOAT, above=1)
    levels: int = opt(3, "scale ladder: number of scales", INT, minimum=1, maximum=12)
    segment_by: str = opt("frames", "cut segments by equal frame counts, durations or distances travelled",
                          choices=("frames", "time", "distance"))
    negatives: int | str | None = opt(None, "negative segments per SVM, or \"all\" (default 29, paper 9)",
                                      NEGATIVES, check=_negatives_check)
    include_neighbours: bool = opt(False, "allow a segment's neighbours (the default: places within 10 frames; the "
                                          "paper: the adjacent segments) as its negatives", BOOL)
    folds: int = opt(5, "cross-validation folds", INT, minimum=2, maximum=50)
    grid: str | None = opt(None, "C and gamma: cross-validated over the paper's 12 x 15 grid, over every other power "
                                 "(coarse), or fixed (C = 1, gamma = 2^-5; the default)", choices=("paper", "coarse", "fixed"))
    firing: str | None = opt(None, "paper: the firing score from the mean decision value, logistic (default) or each "
                                   "SVM's Platt sigmoid", choices=("logistic", "platt"))
    decision: str | None = opt(None, "default recogniser: how the evidence becomes a place: hypotheses (candidate "
                                     "places from a nearest-neighbour index followed as a bounded set of hypotheses, "
                                     "either way along the route, at any speed, with stops, online or smoothed, \"not on "
                                     "this route\"; cost independent of the route's length), filter (0.5's dense place "
                                     "filter over every reference frame, forward only) or lines (the straight-line "
                                     "sequence search of 0.4, for traverses at one pace)" + FROM_CONFIG,
                               choices=("hypotheses", "filter", "lines"))
    sequence_length: int | None = opt(None, "--decision lines: frames in the sequence search (default 20; longer "
                                            "is surer, but places need that many frames)", INT, minimum=1, maximum=1000)
    # numpy's seeds are 32-bit; more processes than this are more than any machine runs usefully.
    seed: int = opt(0, "seed of the negative segments' draw and of the PCA", INT, minimum=0, maximum=2**32 - 1)
    jobs: int = opt(0, "processes for SVM training (0 = all cores); results do not depend on it", INT, minimum=0,
                    maximum=128, manifest=False)
    threads: int = opt(0, "threads per SVM's grid search (its gammas; 0 = the cores left to each process); results "
                          "do not depend on it", INT, minimum=0, maximum=256, manifest=False)

    def validate(self) -> None:
        super().validate()
        ladder = self.finest is not None or self.ratio is not None
        if ladder and self.scales is not None:
            raise OptionError("scales", "give either --scales or a ladder (--finest with --ratio), not both")
        if ladder and (self.finest is None or self.ratio is None):
            raise OptionError("finest" if self.finest is None else "ratio", "a scale ladder needs both --finest and --ratio")
        # An option the chosen recogniser would not use is refused, not ignored.
        fusing = RECOGNISERS[self.config].decide != "verify"
        for name in ("decision", "sequence_length"):
            if getattr(self, name) is not None and not fusing:
                raise OptionError(name, f"applies to the default recogniser, not to --config {self.config} (whose "
                                        "places come from the multi-scale verification)")
        if self.sequence_length is not None and fusing and self.decision != "lines":
            raise OptionError("sequence_length", "applies to --decision lines (the straight-line sequence search); "
                                                 "the hypotheses and the place filter follow sequences of any length")
        if self.firing is not None and fusing:
            raise OptionError("firing", f"applies to --config paper (firing scores of the multi-scale verification); "
                                        f"the {self.config} recogniser compares standardised SVM decisions instead")
        if self.segment_sizes is not None and (self.scales is not None or ladder):
            raise OptionError("segment_sizes", "give one of --segment-sizes, --scales or a ladder (--finest, --ratio)")


@dataclass
class Recognising(Options):
    """How the place filter answers (the default recogniser; `match` and `run`)."""

    online: bool = opt(False, "place filter: each frame's answer from that frame and the ones before it (as a robot "
                              "driving gets it; off: smoothed over the whole query)", BOOL)
    motion: str | None = _motion()


@dataclass
class MatchOptions(RecordingInput, Recognising):
    reference: Path | None = _reference()


def _rate_check(value) -> str | None:
    if isinstance(value, str):
        return None if value == "max" else f"a number or \"max\", got {value!r}"
    return None if 0.01 <= value <= 1000 else f"must be between 0.01 and 1000 (or max), got {value}"


def _host_check(host: str) -> str | None:
    return None if host and not any(c.isspace() for c in host) and "/" not in host else f"not a host name: {host!r}"


@dataclass
class LiveOptions(Topics):
    """`mcaplace live`: how the source plays (its topics and clock, if a recording), where its answers are
    served, what is recorded."""

    rate: float | str = opt(1.0, "pace of a recording, video or folder: 1 as recorded, 4 four times faster, max as "
                                 "fast as recognition goes (a camera goes at its own); a frame that falls behind "
                                 "the pace is dropped and counted", RATE, check=_rate_check, manifest=False)
    host: str = opt("127.0.0.1", "address the Foxglove WebSocket server listens on: the protocol has no "
                                 "authentication, so only this machine unless you say otherwise (0.0.0.0: every "
                                 "network)", metavar="HOST", manifest=False, check=_host_check)
    port: int = opt(8765, "its port (0: a free one, printed)", INT, minimum=0, maximum=65535, manifest=False)
    serve: bool = opt(True, "no WebSocket server: recognise and record only (with -o)", BOOL, manifest=False)
    reference: Path | None = _reference()
    fps: float | None = _fps()
    motion: str | None = _motion()
    max_frames: int | None = _max_frames(manifest=False)
    overwrite: bool = _overwrite()


GROUND_TRUTH_HELP = ("index (frame i of the query is frame i of the reference), position (GPS or poses of both "
                     "traverses, within --metres), or a CSV file with the columns query,reference (frame indices; "
                     "several rows per query allowed)")


@dataclass
class EvaluateOptions(Options):
    ground_truth: str = opt("index", GROUND_TRUTH_HELP, metavar="index|position|FILE.csv")
    tolerance: int = opt(2, "ground truth tolerance in frames (index and CSV truth): an answer within this many "
                               "frames of the true one is right (2: the usual tolerance on Nordland)", INT, minimum=0,
                         maximum=100_000)
    segment_tolerance: int = opt(0, "accept answers this many segments off", INT, minimum=0, maximum=100_000)
    metres: float = opt(250.0, "position ground truth radius in metres", FLOAT, above=0)
    level: str = opt("frame", "frame: every query frame's answer is judged (within --tolerance frames or --metres; "
                              "VPR-Bench, SeqSLAM); segment: every finest query segment's (the paper)",
                     choices=("frame", "segment"))
    # Not `sequence_length`: that is train's, the recogniser's own (a manifest key means one thing).
    baseline_length: int | None = opt(None, "sequence length in frames of the SeqSLAM-style baseline (default: the "
                                            "recogniser's, else 20)", INT, minimum=1, maximum=10000)
    baselines: bool = opt(True, "skip the nearest-neighbour and SeqSLAM-style baselines (on: they are evaluated)", BOOL)
    pictures: bool = opt(True, "draw no pictures (PR curves, answers along the route, score matrices): the "
                               "figures and tables only, about 0.7 s less a query, for large batches (on: drawn)",
                         BOOL)
    self_contained: bool = opt(False, "report.mcap carries the matches too (the query's frames and the match "
                                      "streams), so that it opens alone in any viewer (off: it carries only what "
                                      "evaluation adds; open it together with matches.mcap)", BOOL)
    reference: Path | None = _reference("the true place's image beside each answer in report.mcap (checked "
                                        "against the matches' reference)")
    overwrite: bool = _overwrite()

    @property
    def truth_file(self) -> Path | None:
        """The ground-truth CSV, when the truth is a table."""
        return None if self.ground_truth in ("index", "position") else Path(self.ground_truth)


def _scheduler_check(address: str) -> str | None:
    host, sep, port = address.partition("://")[2].rpartition(":") if "://" in address else address.rpartition(":")
    protocol = address.partition("://")[0] if "://" in address else "tcp"
    if protocol not in ("tcp", "tls", "inproc", "ucx", "ws", "wss") or not sep or not host or not port.isdigit() \
            or not 0 < int(port) < 65536:
        return f"expected an address such as tcp://HOST:8786, got {address!r}"
    return None


@dataclass
class BatchOptions(Options):
    scheduler: str | None = opt(None, "address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                                      "(default: a local cluster)", metavar="ADDRESS", manifest=False,
                                check=_scheduler_check)
    workers: int | None = opt(None, "worker processes of the local cluster (default: all cores)", INT, minimum=1,
                              maximum=128, manifest=False)
    worker_timeout: float = opt(60.0, "seconds to wait for a worker (to appear, or while none is left) before "
                                      "failing", FLOAT, above=0, maximum=86400, manifest=False)
    overwrite: bool = opt(False, "recompute everything, ignoring finished outputs", BOOL, manifest=False)
    quiet: bool = opt(False, "no progress", BOOL, manifest=False, cli="")


STAGE_OPTIONS = {"convert": ConvertOptions, "train": TrainOptions, "match": MatchOptions,
                 "evaluate": EvaluateOptions, "live": LiveOptions, "batch": BatchOptions}
