"""Foxglove layouts for the files mcaplace writes, each naming the files' own topics.

One layout per kind of file: a model (its places' images, the route on the map following the place shown,
its SVMs' quality along the route and their raw messages), matches (the
query beside the recognised reference frame, or the query camera where there is no such image; the map;
plots of the recognised frame and of the confidence against time, with the playhead at "now"; the match
messages and the log) and a report opened with its matches (the same, with why: the true place's image
beside the answer, the verdict in words and colour, the verdicts along the whole route, the error in
frames and metres, the evaluation's message and the PR picture). The map follows the query's own GPS at
street level where it has one (else shows the whole route).

Panel configurations follow Foxglove Studio 1.48 (and later versions, which read the same keys).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.outputs.channels import (ANNOTATIONS_TOPIC, ANSWER_COLOUR, CORRECT_COLOUR, EVALUATION_ANNOTATIONS_TOPIC,
                                  EVALUATION_LINE_TOPICS, EVALUATION_MATCH_ANNOTATIONS_TOPIC, EVALUATION_TOPIC,
                                  EVALUATION_TRUTH_TOPIC,
                                  MATCH_IMAGE_TOPIC, LOCATION_TOPIC, LOG_TOPIC, MATCH_TOPIC, NO_MATCH_COLOUR,
                                  NO_TRUTH_COLOUR, PLACE_LINE_TOPIC, POSE_TOPIC, REPORT_IMAGE_PREFIX, ROUTE_COLOUR, ROUTE_TOPICS,
                                  ANSWER_IMAGE_TOPIC, UNSURE, VERDICT_COLOURS, VERDICT_WORDS, VERDICTS, WRONG_COLOUR)
from mcaplace.io.foxglove import hex_colour
from mcaplace.io.images import IMAGE_SCHEMAS
from mcaplace.outputs.modelfile import PLACE_IMAGE_TOPIC, PLACE_LOCATION_TOPIC, SEGMENTS_TOPIC
from mcaplace.io.names import MATCH_META, MODEL_META, REPORT_META
from mcaplace.io.reader import open_recording
from mcaplace.io.schemas import FrameTransform
from mcaplace.outputs.scores import scores_of

KINDS = ("model", "matches", "report")
# Outcome colours, the borders' own (io.channels) as hex.
GREEN, RED, ORANGE, GREY, BLUE = (hex_colour(c) for c in (CORRECT_COLOUR, WRONG_COLOUR, NO_MATCH_COLOUR,
                                                          NO_TRUTH_COLOUR, ANSWER_COLOUR))
TRACK, PLACE = "#303030", "#9467bd"  # the query's own track (dark) and the recognised places (violet) on the map
ROUTE = {topic: hex_colour(ROUTE_COLOUR) for topic in ROUTE_TOPICS}  # teal, under the name of any version
# The answers' lines translucent: Studio draws every line of a file at once and the moment's once more on
# top, so that the lines before are faint and the moment's stands out (1.48 styles a topic, not a message).
FAINT = "66"  # alpha of #RRGGBBAA: 0.4, the moment's line twice over 0.64

_IMAGE_BASE = {
    "cameraState": {"distance": 20, "perspective": True, "phi": 60, "target": [0, 0, 0], "targetOffset": [0, 0, 0],
                    "targetOrientation": [0, 0, 0, 1], "thetaOffset": 45, "fovy": 45, "near": 0.5, "far": 5000},
    "followMode": "follow-pose", "scene": {}, "transforms": {}, "topics": {}, "layers": {},
    "publish": {"type": "point", "poseTopic": "/move_base_simple/goal", "pointTopic": "/clicked_point",
                "poseEstimateTopic": "/initialpose", "poseEstimateXDeviation": 0.5, "poseEstimateYDeviation": 0.5,
                "poseEstimateThetaDeviation": 0.26179939},
}


def _image(topic: str, annotations: list[str] = ()) -> dict:
    return {**_IMAGE_BASE, "imageMode": {"imageTopic": topic,
                                         **({"annotations": {a: {"visible": True} for a in annotations}}
                                            if annotations else {})}}


def _plot(title: str, paths: list[tuple[str, str, str]], x_path: str | None = None, y_range=None) -> dict:
    """A plot of (path, label, colour) series. Against time by default: Studio draws the playhead there (a
    grey bar at "now") and keeps every time plot in step; a number as the path is a reference line."""
    conf = {"title": title,
            "paths": [{"value": v, "enabled": True, "timestampMethod": "receiveTime", "label": label, "color": colour}
                      for v, label, colour in paths],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "left",
            "showPlotValuesInLegend": True, "isSynced": True, "sidebarDimension": 190,
            "xAxisVal": "custom" if x_path else "timestamp"}
    if x_path:
        conf["xAxisPath"] = {"value": x_path, "enabled": True}
    if y_range:
        conf["minYValue"], conf["maxYValue"] = y_range
    return conf


def _map(topics: set[str], colours: dict[str, str], disabled: list[str], view: dict | None,
         follow: str | None) -> dict:
    """The map: following the query's own fix at street level where it has one (errors of tens of metres
    are tens of pixels), else showing the whole route."""
    conf = {"layers": {}, "topicColors": {t: c for t, c in colours.items() if t in topics},
            "disabledTopics": [t for t in disabled if t in topics], "followTopic": follow or "", "layer": "map"}
    conf.update(view or {"zoomLevel": 10})
    if follow:
        conf["zoomLevel"] = FOLLOW_ZOOM
    return conf


FOLLOW_ZOOM = 15  # Leaflet zoom while following the query: about 2-5 m a pixel at any latitude up to 70 degrees


def _split(direction: str, first, second, percent: float) -> dict:
    return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}


def map_view(lat_lon: np.ndarray, width_px: int = 480, height_px: int = 300) -> dict | None:
    """Centre and zoom that show every point (Leaflet's Web Mercator: 256 * 2^zoom pixels round the world)."""
    ok = np.all(np.isfinite(lat_lon), axis=1) & (np.abs(lat_lon[:, 0]) <= 85)
    if not ok.any():
        return None
    lat, lon = lat_lon[ok, 0], lat_lon[ok, 1]
    y = np.degrees(np.log(np.tan(np.pi / 4 + np.radians(lat) / 2)))  # Mercator, in degrees of longitude
    span_x, span_y = max(float(np.ptp(lon)), 1e-6) * 1.2, max(float(np.ptp(y)), 1e-6) * 1.2
    zoom = min(math.log2(width_px * 360 / (256 * span_x)), math.log2(height_px * 360 / (256 * span_y)))
    y_mid = (y.min() + y.max()) / 2
    lat_mid = math.degrees(2 * math.atan(math.exp(math.radians(y_mid))) - math.pi / 2)
    return {"center": {"lat": round(lat_mid, 6), "lon": round(float(lon.min() + lon.max()) / 2, 6)},
            "zoomLevel": int(max(1, min(18, math.floor(zoom))))}


def _raw(topic: str) -> dict:
    return {"topicPath": topic, "diffTopicPath": "", "diffMethod": "custom", "diffEnabled": False,
            "showFullMessageForDiff": False}


def _scene(query_pose: str | None, follow: str | None) -> dict:
    """A 3D panel of the query's pose (dark) and the recognised reference pose (blue), in the odometry's
    frame, following the robot's frame (`follow`, the child frame of its /tf) where there is one."""
    arrow = {"visible": True, "type": "arrow"}
    # In metres, seen from 40 m; the recognised pose larger, so that it shows round the query's where they agree.
    topics = {POSE_TOPIC: {**arrow, "color": BLUE, "arrowScale": [8, 1.6, 1.6]}}
    if query_pose:
        topics[query_pose] = {**arrow, "color": TRACK, "arrowScale": [6, 1, 1]}
    conf = {k: v for k, v in _IMAGE_BASE.items() if k != "cameraState"}
    grid = {"visible": True, "frameLocked": True, "label": "Grid (10 m)", "instanceId": "grid", "layerId": "foxglove.Grid",
            "size": 200, "divisions": 20, "lineWidth": 1, "color": "#a0a0a0", "position": [0, 0, 0],
            "rotation": [0, 0, 0], "order": 1}
    conf.update(cameraState={**_IMAGE_BASE["cameraState"], "distance": 40, "phi": 40}, topics=topics,
                layers={"grid": grid}, followMode="follow-pose" if follow else "follow-none")
    if follow:
        conf["followTf"] = follow
    return conf


def layout(kind: str, topics: set[str], camera: str | None, view: dict | None = None, track: str | None = None,
           poses: tuple[str | None, str | None] = (None, None)) -> dict:
    """The layout of one kind of file (KINDS) with these topics; `camera` is the query's image topic, `track`
    its GPS topic (the map follows it), `poses` its pose topic and the robot's frame (where the recording
    has odometry and no GPS, a 3D panel shows its pose beside the recognised one instead of the map)."""
    if kind not in KINDS:
        raise ValueError(f"layout kind must be one of {', '.join(KINDS)}, not {kind!r}")
    panels: dict[str, dict] = {}
    if kind == "model":
        # The route's places as the reference drove them: the place's image, where it is on the map, its
        # SVMs' quality against time (the playhead at the place shown) and their raw messages.
        panels["Plot!svms"] = _plot("each place's SVM along the reference: separation (share of own-other frame "
                                    "pairs ranked right; 0.5 chance) and trivial (1: says nothing of its place)", [
            (f"{SEGMENTS_TOPIC}.separation", "separation", BLUE),
            (f"{SEGMENTS_TOPIC}.trivial", "trivial", ORANGE)], y_range=(-0.05, 1.05))
        panels["RawMessages!segments"] = _raw(SEGMENTS_TOPIC)
        top = "Plot!svms"
        if PLACE_IMAGE_TOPIC in topics:
            panels["Image!place"] = _image(PLACE_IMAGE_TOPIC)
            top = _split("row", "Image!place", top, 40)
        bottom = "RawMessages!segments"
        if PLACE_LOCATION_TOPIC in topics:
            panels["map!route"] = _map(topics, {**ROUTE, PLACE_LOCATION_TOPIC: PLACE},
                                       [], view, PLACE_LOCATION_TOPIC)
            bottom = _split("row", "map!route", bottom, 60)
        return _wrap(panels, _split("column", top, bottom, 50))
    report = kind == "report"
    # One image of the answer: the report's own (query, answer, true place), else the match image (query,
    # answer), else the camera (a panel beside either would show the query twice).
    if report and ANSWER_IMAGE_TOPIC in topics:
        panels["Image!answer"] = _image(ANSWER_IMAGE_TOPIC)
        first = "Image!answer"
    elif MATCH_IMAGE_TOPIC in topics:
        panels["Image!match"] = _image(MATCH_IMAGE_TOPIC, [EVALUATION_MATCH_ANNOTATIONS_TOPIC] if report else [])
        first = "Image!match"
    else:
        panels["Image!camera"] = _image(camera or "/camera/image/compressed",
                                        [ANNOTATIONS_TOPIC] + ([EVALUATION_ANNOTATIONS_TOPIC] if report else []))
        first = "Image!camera"
    # A report's plots read its own messages (it opens alone); where the traverses are aligned (the demo's),
    # the query frame stands for the true place in a matches file.
    source = EVALUATION_TOPIC if report else MATCH_TOPIC
    true_place = ((f"{EVALUATION_TOPIC}.true_frame", "true", GREEN) if report
                  else (f"{MATCH_TOPIC}.frame_index", "query frame (true where aligned)", GREY))
    panels["Plot!place"] = _plot("reference frame: recognised (-1: none) and true", [
        (f"{source}.place_frame", "recognised", BLUE), true_place])
    panels["Plot!confidence"] = _plot("how sure: confidence; probability of not on this route (no place above 0.5; a wrong answer below 0.5 is unsure)", [
        (f"{source}.confidence", "confidence", BLUE),
        (f"{source}.not_on_route", "not on route", ORANGE),
        (str(UNSURE), "threshold", GREY)], y_range=(0, 1))
    # A report's own lines, not the matches' (opened with it).
    panels["map!route"] = _map(topics, {**ROUTE, track or "/gps": TRACK,
                                        LOCATION_TOPIC: PLACE, PLACE_LINE_TOPIC: BLUE + FAINT, EVALUATION_TRUTH_TOPIC: GREEN,
                                        EVALUATION_LINE_TOPICS["tp"]: GREEN + FAINT,
                                        EVALUATION_LINE_TOPICS["fp"]: RED + FAINT,
                                        EVALUATION_LINE_TOPICS["no_truth"]: GREY + FAINT},
                               [PLACE_LINE_TOPIC] if report else [], view, track if track in topics else None)
    where = "map!route"
    if POSE_TOPIC in topics and track not in topics:
        del panels["map!route"]
        panels["3D!poses"] = _scene(*poses)
        where = "3D!poses"
    panels["RosOut!log"] = {"searchTerms": [], "minLogLevel": 1, "topicToRender": LOG_TOPIC}
    plots = _split("column", "Plot!place", "Plot!confidence", 50)
    if not report:
        panels["RawMessages!match"] = _raw(MATCH_TOPIC)
        left = _split("column", first, plots, 40)
        right = _split("column", where, _split("column", "RawMessages!match", "RosOut!log", 60), 50)
        return _wrap(panels, _split("row", left, right, 62))
    panels["Indicator!verdict"] = {"path": f"{EVALUATION_TOPIC}.verdict", "style": "background",
                                   "fallbackColor": GREY, "fallbackLabel": "",
                                   "rules": [{"operator": "=", "rawValue": VERDICTS[k], "color": hex_colour(VERDICT_COLOURS[k]),
                                              "label": VERDICT_WORDS[k]} for k in VERDICTS]}
    panels["StateTransitions!outcome"] = {"paths": [{"value": f"{EVALUATION_TOPIC}.verdict",
                                                     "timestampMethod": "receiveTime", "label": "verdict"}],
                                          "isSynced": True}
    panels["Plot!error"] = _plot("how far off: the answer from the true place, in frames and metres", [
        (f"{EVALUATION_TOPIC}.error_frames", "frames", RED),
        (f"{EVALUATION_TOPIC}.error_m", "metres", ORANGE)])
    # What the evaluation says of this frame: verdict, error in frames and metres, confidence, travelled.
    panels["RawMessages!evaluation"] = _raw(EVALUATION_TOPIC)
    panels["Image!pr"] = _image(REPORT_IMAGE_PREFIX + "pr_curves")
    plots = _split("column", _split("column", "Plot!place", "Plot!error", 50), "Plot!confidence", 64)
    # The strip of verdicts tall enough for its row at 1280 x 720 (about 45 px under its title).
    left = _split("column", _split("column", first, "StateTransitions!outcome", 70), plots, 38)
    text = _split("row", "RawMessages!evaluation", _split("column", "Image!pr", "RosOut!log", 50), 45)
    # The verdict tall enough for its two lines of words at 1280 x 720 too (Studio draws them in one large font).
    right = _split("column", "Indicator!verdict", _split("column", where, text, 55), 20)
    return _wrap(panels, _split("row", left, right, 62))


def _wrap(panels: dict, tree: dict) -> dict:
    return {"configById": panels, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": tree}


def _kind_of(metadata: dict) -> str | None:
    for name, kind in ((REPORT_META, "report"), (MATCH_META, "matches"), (MODEL_META, "model")):
        if name in metadata:
            return kind
    return None


def layout_for(paths: list[Path]) -> dict:
    """The layout for these files opened together (matches.mcap and report.mcap, say): the kind of the
    most telling one, their topics, the query's camera topic and a view of the route's GPS."""
    kinds, topics, camera, track, fixes = [], set(), None, None, []
    pose, follow = None, None
    for path in paths:
        with open_recording(path) as rec:
            kind = _kind_of(rec.metadata())
            if kind is None:
                raise McaplaceError(path, "is not a file mcaplace wrote (no mcaplace.model, .match or .report metadata)")
            kinds.append(kind)
            channels = rec.channels()
            topics |= {c.topic for c in channels}
            camera = camera or next((c.topic for c in channels if c.schema_name in IMAGE_SCHEMAS
                                     and not c.topic.startswith("/mcaplace/")), None)
            track = track or next((c.topic for c in channels if c.schema_name == "foxglove.LocationFix"
                                   and not c.topic.startswith("/mcaplace/")), None)
            pose = pose or next((c.topic for c in channels if c.schema_name == "foxglove.PoseInFrame"
                                 and not c.topic.startswith("/mcaplace/")), None)
            tf = next((c.topic for c in channels if c.schema_name == "foxglove.FrameTransform"), None)
            if follow is None and tf is not None:  # the robot's frame: the child of its first transform
                follow = next((FrameTransform.FromString(m.data).child_frame_id for _, _, m in rec.iter_messages([tf])),
                              None)
            # The view holds the query's track and the whole reference route, where every recognised place
            # lies (a wrong one may be far off): from the matches' own arrays, not by reading every message.
            z = scores_of(rec) if not fixes else None
            if z is not None:
                fixes += [z[k] for k in ("query_positions", "reference_positions") if k in z and z[k].shape[1] == 2]
    kind = max(kinds, key=KINDS.index)
    return layout(kind, topics, camera, map_view(np.concatenate(fixes).astype(np.float64)) if fixes else None, track,
                  (pose, follow))


def write_layout(data: dict, path: Path) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")
