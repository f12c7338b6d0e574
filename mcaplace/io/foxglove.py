"""Builders of the Foxglove messages mcaplace writes (so that stages never touch protobuf classes)."""

from __future__ import annotations

import json

from google.protobuf.timestamp_pb2 import Timestamp

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from mcaplace.io import utf8
from mcaplace.io.schemas import (CompressedImage, FrameTransform, GeoJSON, ImageAnnotations, LocationFix, Log,
                                 PoseInFrame)

LOG_LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}


def stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=int(t_ns) // 1_000_000_000, nanos=int(t_ns) % 1_000_000_000)


def compressed_image(t_ns: int, data: bytes, fmt: str, frame_id: str = "camera") -> CompressedImage:
    return CompressedImage(timestamp=stamp(t_ns), frame_id=frame_id, data=data, format=fmt)


def location_fix(t_ns: int, latitude: float, longitude: float, altitude: float = 0.0, frame_id: str = "gps",
                 accuracy_m: float | None = None) -> LocationFix:
    """A fix; with `accuracy_m`, a radius in metres that the Map draws as a disc round the fix of the moment
    (a diagonal covariance of that standard deviation east and north)."""
    if accuracy_m is None:
        return LocationFix(timestamp=stamp(t_ns), frame_id=frame_id, latitude=latitude, longitude=longitude,
                           altitude=altitude, position_covariance_type=LocationFix.UNKNOWN)
    v = float(accuracy_m) ** 2
    return LocationFix(timestamp=stamp(t_ns), frame_id=frame_id, latitude=latitude, longitude=longitude,
                       altitude=altitude, position_covariance=[v, 0, 0, 0, v, 0, 0, 0, v],
                       position_covariance_type=LocationFix.DIAGONAL_KNOWN)


def pose_in_frame(t_ns: int, xyz, quat, frame_id: str = "odom") -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(t_ns), frame_id=frame_id, pose=Pose(
        position=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3])))


def frame_transform(t_ns: int, xyz, quat, parent: str = "odom", child: str = "base_link") -> FrameTransform:
    return FrameTransform(timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                          rotation=Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]))


def log(t_ns: int, message: str, level: str = "info", name: str = "mcaplace") -> Log:
    return Log(timestamp=stamp(t_ns), level=LOG_LEVELS[level], message=utf8.text(message), name=utf8.text(name))


def hex_colour(rgb: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


def geojson_line(lat_lon: list[tuple[float, float]], rgb: tuple[float, float, float], name: str,
                 weight: float = 3.0) -> GeoJSON:
    """A LineString through (latitude, longitude) points, in one colour (the Map panel reads the feature's
    `style`) and named (its tooltip). GeoJSON puts longitude first."""
    feature = {"type": "Feature", "geometry": {"type": "LineString",
                                               "coordinates": [[round(lon, 7), round(lat, 7)] for lat, lon in lat_lon]},
               "properties": {"name": name, "style": {"color": hex_colour(rgb), "weight": weight, "opacity": 0.9}}}
    return GeoJSON(geojson=json.dumps(feature, separators=(",", ":")))


# No feature: what a line topic carries at a frame without a line, so that a viewer that draws a topic's
# latest message as "now" (the Map) draws no stale line of an earlier frame as this frame's.
NO_FEATURES = GeoJSON(geojson='{"type":"FeatureCollection","features":[]}')


def color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def image_annotations(t_ns: int, texts: list[tuple[float, float, str]], box: tuple[float, float, float, float] | None,
                      box_color: Color, font_size: float = 12.0, thickness: float = 2.0) -> ImageAnnotations:
    """Text labels at (x, y) pixel positions and an optional outline box (x0, y0, x1, y1), a line loop."""
    points = []
    if box is not None:
        x0, y0, x1, y1 = box
        points.append(PointsAnnotation(timestamp=stamp(t_ns), type=PointsAnnotation.LINE_LOOP, outline_color=box_color,
                                       thickness=thickness, points=[Point2(x=x0, y=y0), Point2(x=x1, y=y0),
                                                                    Point2(x=x1, y=y1), Point2(x=x0, y=y1)]))
    return ImageAnnotations(
        points=points,
        texts=[TextAnnotation(timestamp=stamp(t_ns), position=Point2(x=x, y=y), text=utf8.text(text), font_size=font_size,
                              text_color=color(1, 1, 1), background_color=color(0, 0, 0, 0.6)) for x, y, text in texts])
