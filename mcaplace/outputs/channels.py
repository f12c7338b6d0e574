"""The channels `match` writes (and a live run would publish): their topics, schemas and colours, and one
method per channel that makes its message. Stages hand over plain values (a frame's match message, its
image, its GPS fix); only this package and mcaplace.io know the Foxglove message classes.

Every item is (topic, log time, message), written by mcaplace.io.RecordingWriter in log-time order.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np

from mcaplace.io import foxglove as fg
from mcaplace.io.images import encode_image
from mcaplace.io.schemas import CompressedImage, GeoJSON, ImageAnnotations, LocationFix, Log, PoseInFrame

MATCH_TOPIC = "/mcaplace/match"
MATCH_IMAGE_TOPIC = "/mcaplace/match/image"
ANNOTATIONS_TOPIC = "/mcaplace/match/annotations"
LOCATION_TOPIC = "/mcaplace/match/location"
PLACE_LINE_TOPIC = "/mcaplace/match/place_line"
# The reference's GPS track, once: the recognised place's context. Studio 1.48 draws a map's topics in the
# order of their names, the last on top: the route's name sorts before every line's, so that it lies under them.
ROUTE_TOPIC = "/mcaplace/basemap/route"
ROUTE_TOPICS = (ROUTE_TOPIC, "/mcaplace/reference/route")  # and its name in files written before
POSE_TOPIC = "/mcaplace/match/pose"
SCORES_TOPIC = "/mcaplace/scores"
LOG_TOPIC = "/mcaplace/log"
MATCH_TOPICS = frozenset({MATCH_TOPIC, MATCH_IMAGE_TOPIC, ANNOTATIONS_TOPIC, LOCATION_TOPIC, PLACE_LINE_TOPIC, POSE_TOPIC,
                          SCORES_TOPIC, LOG_TOPIC, ROUTE_TOPIC})  # what MatchChannels may register
NOT_ON_ROUTE = "not on this route"
PANEL_HEIGHT = 96  # the side-by-side image is scaled up so that small frames and their labels are legible
ANSWER_HEIGHT, CAPTION = 64, 18  # the report's answer image: frames, and the caption strip above each
# JPEG quality of the side-by-side and answer images: at 70 their labels and frames read as at 85 (looked at
# side by side, 3x enlarged) and they are a third smaller; the answer image a frame is still the largest
# channel of a report (full Nordland: 16.4 MB of a run's 42 MB at 70, 17.8 at 75).
MATCH_IMAGE_QUALITY = 70

# Outcome colours, the same in every file mcaplace writes (docs/viewer.md has the legend).
ANSWER_COLOUR = (0.15, 0.55, 1.0)     # blue: an answer (matches.mcap)
NO_MATCH_COLOUR = (1.0, 0.6, 0.0)     # orange: no coherent match
CORRECT_COLOUR = (0.1, 0.85, 0.2)     # green: a correct answer (report.mcap)
WRONG_COLOUR = (0.95, 0.15, 0.15)     # red: a wrong answer (report.mcap)
NO_TRUTH_COLOUR = (0.6, 0.6, 0.6)     # grey: no ground truth (report.mcap)
ROUTE_COLOUR = (0.2, 0.7, 0.7)        # teal: the reference route
ROUTE_POINTS = 2000                   # the route's line through at most this many of its fixes
OUTCOME_COLOURS = {"tp": CORRECT_COLOUR, "fp": WRONG_COLOUR, "no_match": NO_MATCH_COLOUR, "no_truth": NO_TRUTH_COLOUR}
OUTCOME_TEXT = {"tp": "correct", "fp": "wrong place", "no_match": "no coherent match", "no_truth": "no ground truth"}
NO_COHERENT_MATCH = OUTCOME_TEXT["no_match"]  # the paper's words for no answer (its verification)
UNSURE = 0.5  # a wrong answer below this confidence is "unsure": the recogniser said it might be wrong

# Each frame's verdict (mcaplace.Evaluation.verdict): the outcome in words, a wrong answer split by its
# confidence. The words are chosen so that Studio's State Transitions panel, which colours a string by its
# hash (string-hash modulo its 29 colours), draws them in the outcome's own colour: green, red, pink (a wrong
# answer the recogniser doubted), orange and grey; tests/test_viewer.py checks the hashes.
VERDICTS = {"tp": "correct place", "fp": "wrong place - certain", "fp_unsure": "wrong place, uncertain",
            "no_match": "not on route", "no_coherent": "scales disagree", "no_truth": "no truth here"}
VERDICT_COLOURS = {"tp": CORRECT_COLOUR, "fp": WRONG_COLOUR, "fp_unsure": (0.95, 0.6, 0.7),
                   "no_match": NO_MATCH_COLOUR, "no_coherent": NO_MATCH_COLOUR, "no_truth": NO_TRUTH_COLOUR}
# The Indicator's words: Studio draws them in one large font without wrapping, a line break where the label
# has one; at most 7 letters a line fit its panel (the top of the layout's right column) at 1280 px.
VERDICT_WORDS = {"tp": "CORRECT", "fp": "WRONG", "fp_unsure": "WRONG\nunsure", "no_match": "NOT ON\nROUTE",
                 "no_coherent": "NO\nMATCH", "no_truth": "NO\nTRUTH"}


def verdict_of(outcome: str, confidence: float, verification: bool = False) -> str:
    """The key of VERDICTS for an outcome, the answer's confidence and whether the paper's verification
    decided (no answer there: its scales disagree, "no coherent match"; else "not on this route")."""
    if outcome == "no_match" and verification:
        return "no_coherent"
    return "fp_unsure" if outcome == "fp" and confidence < UNSURE else outcome


# The channels `evaluate` adds in report.mcap.
EVALUATION_TOPIC = "/mcaplace/evaluation"
EVALUATION_ANNOTATIONS_TOPIC = "/mcaplace/evaluation/annotations"
EVALUATION_MATCH_ANNOTATIONS_TOPIC = "/mcaplace/evaluation/match_annotations"  # on /mcaplace/match/image
# The query, its answer and its true place side by side, framed in the verdict's colour (evaluate --reference).
ANSWER_IMAGE_TOPIC = "/mcaplace/evaluation/image"
# One line topic per outcome: viewers that ignore a GeoJSON feature's own style (Studio 1.48) colour by topic,
# and draw the topics in name order: "wrong" sorts last, so that a wrong answer's line is on top.
EVALUATION_LINE_TOPICS = {"tp": "/mcaplace/evaluation/place_line/correct", "fp": "/mcaplace/evaluation/place_line/wrong",
                          "no_truth": "/mcaplace/evaluation/place_line/no_truth"}
# The true place as a fix whose accuracy is the ground truth's tolerance in metres: the Map draws the fix of
# the moment dark in a disc of that radius (an answer's line that ends in it is right), the others faint.
# Its name sorts before the lines': the disc lies under them.
EVALUATION_TRUTH_TOPIC = "/mcaplace/evaluation/ground_truth"
REPORT_IMAGE_PREFIX = "/mcaplace/report/"


def outcome_annotations(t: int, size: tuple[int, int], lines: list[str], rgb: tuple[float, float, float],
                        ring: int = 0, first_line: int = 0):
    """A coloured border around the image (drawn by every Foxglove version) and text lines (drawn where
    the viewer draws text), sized to the image: a tenth of its height per line. `ring` 1 draws the border
    inside ring 0's, so that the match's outcome and the evaluation's both show on one image."""
    height, width = size
    font, thick = max(1.0, height / 10), max(1.0, height / 24)
    inset = thick * (0.5 + 1.2 * ring)
    texts = [(thick * 3, thick * 3 + font * (first_line + k + 1) * 1.1, line) for k, line in enumerate(lines)]
    return fg.image_annotations(t, texts, (inset, inset, width - inset, height - inset), fg.color(*rgb),
                                font_size=font, thickness=thick)


def place_line(query_fix, msg: dict, rgb: tuple[float, float, float], label: str = "recognised place"):
    """The Map's line from where the query frame was (its own fix) to where it is recognised."""
    return fg.geojson_line([(float(query_fix[0]), float(query_fix[1])),
                            (msg["place_latitude"], msg["place_longitude"])], rgb,
                           f"query frame {msg['frame_index']}: {label} = reference frame {msg['place_frame']}")


def panel_image(image: np.ndarray, height: int = PANEL_HEIGHT) -> np.ndarray:
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    scale = height / image.shape[0]
    return cv2.resize(image, (max(1, int(round(image.shape[1] * scale))), height),
                      interpolation=cv2.INTER_NEAREST if scale >= 1 else cv2.INTER_AREA)


def _labelled(image: np.ndarray, label: str, colour: tuple[int, int, int]) -> np.ndarray:
    image = image.copy()
    cv2.rectangle(image, (0, 0), (image.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(image, label, (8, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)  # clear of the border
    return image


def side_by_side(query: np.ndarray, reference: np.ndarray | None, q_label: str, r_label: str,
                 border: tuple[float, float, float], empty: str = NO_COHERENT_MATCH) -> np.ndarray:
    """The query frame (left) beside the recognised reference frame (right), framed in the outcome colour."""
    left = _labelled(panel_image(query), q_label, (255, 255, 255))
    if reference is None:
        right = np.zeros_like(left)
        cv2.putText(right, empty, (8, PANEL_HEIGHT // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 150, 255), 2, cv2.LINE_AA)
    else:
        right = _labelled(cv2.resize(reference, (left.shape[1], PANEL_HEIGHT), interpolation=cv2.INTER_NEAREST),
                          r_label, (255, 255, 255))  # white, as the query's: green is for "correct" alone
    image = np.hstack([left, np.full((PANEL_HEIGHT, 4, 3), 255, np.uint8), right])
    bgr = tuple(int(255 * c) for c in border[::-1])
    cv2.rectangle(image, (1, 1), (image.shape[1] - 2, image.shape[0] - 2), bgr, 3)
    return image



class MatchChannels:
    """Registers the match channels on `out` (a RecordingWriter, or anything with its json_channel and
    protobuf_channel) and makes their messages, frame by frame."""

    def __init__(self, out, image_size: tuple[int, int], position_kind: str | None, lines_on_map: bool,
                 pose_frame: str = "odom", scores: bool = False, match_image: bool = False):
        self.image_size, self.kind, self.lines_on_map = image_size, position_kind, lines_on_map
        self.pose_frame = pose_frame
        out.json_channel(MATCH_TOPIC, "mcaplace.PlaceMatch")
        out.protobuf_channel(ANNOTATIONS_TOPIC, ImageAnnotations)
        if scores:  # the paper's distributions, per finest query segment
            out.json_channel(SCORES_TOPIC, "mcaplace.ScaleScores")
        out.protobuf_channel(LOG_TOPIC, Log)
        if position_kind == "gps":
            out.protobuf_channel(LOCATION_TOPIC, LocationFix)
        elif position_kind == "pose":
            out.protobuf_channel(POSE_TOPIC, PoseInFrame)
        if lines_on_map:
            out.protobuf_channel(PLACE_LINE_TOPIC, GeoJSON)
        if match_image:
            out.protobuf_channel(MATCH_IMAGE_TOPIC, CompressedImage)
        if position_kind == "gps":
            out.protobuf_channel(ROUTE_TOPIC, GeoJSON)

    @staticmethod
    def route(t: int, lat_lon: np.ndarray, name: str):
        """The reference route as one line (at most ROUTE_POINTS fixes, evenly spread), at the first frame."""
        points = np.asarray(lat_lon, np.float64)
        points = points[np.all(np.isfinite(points), axis=1)]
        if len(points) > ROUTE_POINTS:
            points = points[np.linspace(0, len(points) - 1, ROUTE_POINTS).round().astype(np.int64)]
        return ROUTE_TOPIC, t, fg.geojson_line([(float(a), float(b)) for a, b in points], ROUTE_COLOUR,
                                               f"the reference route ({name})", weight=2.0)

    @staticmethod
    def log(t: int, text: str):
        return LOG_TOPIC, t, fg.log(t, text)

    @staticmethod
    def scores(t: int, message: dict):
        return SCORES_TOPIC, t, message

    def frame(self, t: int, msg: dict, n_scales: int, query_fix=None, query_image: np.ndarray | None = None,
              reference_image: np.ndarray | None = None):
        """The items of one query frame: its match message, the border and text on its image, where it is
        recognised (a fix or a pose, and the line from its own fix), and the side-by-side image when the
        query frame is given."""
        t = int(t)
        place = msg["place_frame"]
        colour = ANSWER_COLOUR if place >= 0 else NO_MATCH_COLOUR
        lines = ([f"place: reference frame {place}", f"confidence {msg['confidence']:.3f}"] if place >= 0
                 else [NOT_ON_ROUTE, f"probability {msg['not_on_route']:.3f}"] if "not_on_route" in msg
                 else [NO_COHERENT_MATCH, f"scales in agreement {msg['scales_in_agreement']}/{n_scales}"])
        items = [(MATCH_TOPIC, t, msg), (ANNOTATIONS_TOPIC, t, outcome_annotations(t, self.image_size, lines, colour))]
        if place >= 0 and self.kind == "gps":
            items.append((LOCATION_TOPIC, t, fg.location_fix(t, msg["place_latitude"], msg["place_longitude"],
                                                            frame_id="recognised_place")))
            if self.lines_on_map and query_fix is not None and np.all(np.isfinite(query_fix)):
                items.append((PLACE_LINE_TOPIC, t, place_line(query_fix, msg, ANSWER_COLOUR)))
        elif self.lines_on_map and self.kind == "gps":
            items.append((PLACE_LINE_TOPIC, t, fg.NO_FEATURES))  # no answer: no line "now"
        elif place >= 0 and self.kind == "pose":
            items.append((POSE_TOPIC, t, fg.pose_in_frame(t, (msg["place_x"], msg["place_y"], msg["place_z"]),
                                                         (0.0, 0.0, 0.0, 1.0), self.pose_frame)))
        if query_image is not None:
            r_label = f"reference {place} ({msg['confidence']:.2f} sure)" if place >= 0 else ""
            img = side_by_side(query_image, reference_image if place >= 0 else None,
                               f"query frame {msg['frame_index']}", r_label, colour, lines[0])
            items.append((MATCH_IMAGE_TOPIC, t, fg.compressed_image(t, encode_image(img, "jpeg", MATCH_IMAGE_QUALITY),
                                                             "jpeg", "match")))
        return items


class ReportChannels:
    """Registers what `evaluate` adds in report.mcap on `out` and makes its messages, frame by frame: the
    per-frame outcome, borders by outcome on the camera and on the match image, the outcome-coloured line
    from the query's fix to the recognised place, the pictures and the verdict in the log."""

    def __init__(self, out, level: str, method: str, image_size: tuple[int, int],
                 match_size: tuple[int, int] | None, lines_on_map: bool, pictures: list[str], answer_images: bool = False):
        self.image_size, self.match_size, self.lines_on_map = image_size, match_size, lines_on_map
        out.json_channel(EVALUATION_TOPIC, "mcaplace.Evaluation", {"level": level, "method": method})
        if answer_images:
            out.protobuf_channel(ANSWER_IMAGE_TOPIC, CompressedImage)
        out.protobuf_channel(EVALUATION_ANNOTATIONS_TOPIC, ImageAnnotations)
        if match_size is not None:
            out.protobuf_channel(EVALUATION_MATCH_ANNOTATIONS_TOPIC, ImageAnnotations)
        if lines_on_map:
            out.protobuf_channel(EVALUATION_TRUTH_TOPIC, LocationFix)
            for topic in EVALUATION_LINE_TOPICS.values():
                out.protobuf_channel(topic, GeoJSON)
        out.protobuf_channel(LOG_TOPIC, Log)  # registered before any copy: a copied /mcaplace/log shares it
        for name in pictures:
            out.protobuf_channel(REPORT_IMAGE_PREFIX + name, CompressedImage)

    log = staticmethod(MatchChannels.log)

    @staticmethod
    def picture(t: int, name: str, png: bytes):
        return REPORT_IMAGE_PREFIX + name, t, fg.compressed_image(t, png, "png", name)

    @staticmethod
    def answer_image(t: int, msg: dict, verdict: str, query: np.ndarray, answer: np.ndarray | None,
                     truth: np.ndarray | None, none: str):
        """The query frame, the recognised reference frame (`answer`; None: `none`, the words for no answer)
        and the true place's (`truth`; None where the frame has no truth), labelled with the error, framed in
        the colour of `verdict` (a key of VERDICTS): what the answer was and what it should have been."""
        bgr = tuple(int(255 * c) for c in VERDICT_COLOURS[verdict][::-1])
        # Frames at ANSWER_HEIGHT under a caption strip of their own (not over them): a third of the match
        # image's pixels, so that a report of every frame stays small (the viewer scales the panel up).
        first = panel_image(query, ANSWER_HEIGHT)
        width = first.shape[1]

        def panel(image, label, empty):
            strip = np.zeros((CAPTION, width, 3), np.uint8)
            cv2.putText(strip, label, (4, CAPTION - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
            if image is None:
                body = np.zeros((ANSWER_HEIGHT, width, 3), np.uint8)
                cv2.putText(body, empty, (6, ANSWER_HEIGHT // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, bgr, 1, cv2.LINE_AA)
            else:
                body = cv2.resize(image, (width, ANSWER_HEIGHT), interpolation=cv2.INTER_AREA)
            return np.vstack([strip, body])

        place = msg["place_frame"]
        metres = msg.get("error_m")
        # Short enough for the strip (about 20 characters): the error in frames, then in m or km.
        error = "" if "error_frames" not in msg else f" {msg['error_frames']:+d}fr" + (
            "" if metres is None else f" {metres:.0f}m" if metres < 1000 else f" {metres / 1000:.1f}km")
        gap = np.full((CAPTION + ANSWER_HEIGHT, 4, 3), 255, np.uint8)
        image = np.hstack([panel(first, f"query {msg['frame_index']}", ""), gap,
                           panel(answer, f"answer {place} ({msg['confidence']:.2f})" if place >= 0 else "answer", none),
                           gap, panel(truth, f"true {msg.get('true_frame', -1)}{error}", "no ground truth")])
        cv2.rectangle(image, (1, 1), (image.shape[1] - 2, image.shape[0] - 2), bgr, 3)
        return ANSWER_IMAGE_TOPIC, int(t), fg.compressed_image(
            int(t), encode_image(image, "jpeg", MATCH_IMAGE_QUALITY), "jpeg", "answer")

    def frame(self, t: int, msg: dict, lines: list[str], match: dict, query_fix=None, truth=None):
        """`msg` the mcaplace.Evaluation message, `lines` the border's text, `match` the frame's match message,
        `query_fix` where the query was, `truth` where its true place is and how far round it a right answer
        may be (latitude, longitude, metres)."""
        t = int(t)
        outcome = msg["outcome"]
        colour = OUTCOME_COLOURS[outcome]
        items = [(EVALUATION_TOPIC, t, msg), (EVALUATION_ANNOTATIONS_TOPIC, t, outcome_annotations(
            t, self.image_size, lines, colour, ring=1, first_line=2))]
        if self.match_size is not None:  # the side-by-side image framed in the outcome's colour
            items.append((EVALUATION_MATCH_ANNOTATIONS_TOPIC, t, outcome_annotations(t, self.match_size, [], colour,
                                                                                   ring=1)))
        if self.lines_on_map and truth is not None and np.all(np.isfinite(truth)):
            items.append((EVALUATION_TRUTH_TOPIC, t, fg.location_fix(t, float(truth[0]), float(truth[1]),
                                                                   frame_id="true_place", accuracy_m=float(truth[2]))))
        if self.lines_on_map:
            line = query_fix is not None and "place_latitude" in match and np.all(np.isfinite(query_fix))
            for key, topic in EVALUATION_LINE_TOPICS.items():
                # The frame's line on its outcome's topic; the others "now" have none (the Map draws each
                # topic's latest message as the moment's: an earlier frame's line would stand for this one).
                items.append((topic, t, place_line(query_fix, match, colour, OUTCOME_TEXT[outcome])
                              if line and key == outcome else fg.NO_FEATURES))
        return items


# What a reader of /mcaplace/match takes from each message (evaluate's report), with the type it must have:
# a crafted or damaged matches file is refused in one line, not a crash deep in the report.
MATCH_FIELDS = {"frame_index": int, "query_segment": int, "confidence": float, "not_on_route": float,
                "place_latitude": float, "place_longitude": float}


def read_match_messages(rec, most_confident: float = 1.0) -> dict[int, dict]:
    """The /mcaplace/match messages of an open recording by frame_index, each checked: a JSON object with a
    frame_index (a whole number from 0, each once) and, where present, the fields of MATCH_FIELDS of their
    types (finite numbers; a probability within 0..1, a confidence within 0..`most_confident`: the decision
    rule's, mcaplace.evaluate.scores.most_confident). Raises ValueError naming the message."""
    out: dict[int, dict] = {}
    for _, _, message in rec.iter_messages([MATCH_TOPIC]):
        where = f"{MATCH_TOPIC} message at log time {message.log_time}"
        try:
            m = json.loads(message.data)
        except (ValueError, RecursionError):
            raise ValueError(f"{where} is not JSON") from None
        if not isinstance(m, dict) or "frame_index" not in m:
            raise ValueError(f"{where} is not an object with a frame_index")
        for name, kind in MATCH_FIELDS.items():
            if name not in m:
                continue
            v = m[name]
            ok = (isinstance(v, int) and not isinstance(v, bool)) if kind is int else \
                (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))
            top = {"confidence": most_confident, "not_on_route": 1.0}.get(name)
            if not ok or (kind is int and v < 0) or (top is not None and not 0 <= v <= top):
                raise ValueError(f"{where}: {name} is {str(v)[:40]!r}, not a {'whole number from 0' if kind is int else 'finite number'}"
                                 + ("" if top is None else " from 0" if top == math.inf else " within 0..1"))
        if m["frame_index"] in out:
            raise ValueError(f"{where}: frame_index {m['frame_index']} comes twice")
        out[m["frame_index"]] = m
    return out
