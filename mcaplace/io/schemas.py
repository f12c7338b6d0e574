"""Schemas that mcaplace writes: Foxglove's well-known protobuf schemas and its own JSON Schemas."""

from __future__ import annotations

import functools
import json

from google.protobuf import descriptor_pb2
from google.protobuf.message import Message as ProtoMessage

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from mcaplace.resources import schemas_dir

# The Foxglove message types mcaplace reads or writes, by their exact schema names.
FOXGLOVE_TYPES: dict[str, type[ProtoMessage]] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (CompressedImage, RawImage, LocationFix, PoseInFrame, FrameTransform, ImageAnnotations, Log)
}


@functools.cache
def protobuf_schema_data(cls: type[ProtoMessage]) -> bytes:
    """A serialized FileDescriptorSet holding the message's file and everything it imports (MCAP's rule)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add(dependency)
        file_descriptor.CopyToProto(fds.file.add())

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


@functools.cache
def json_schema(name: str) -> dict:
    """The JSON Schema of mcaplace's own message `name` (e.g. "mcaplace.PlaceMatch"), from schemas/."""
    path = schemas_dir() / f"{name}.json"
    if not path.is_file():
        raise KeyError(f"no JSON Schema {name!r} in {schemas_dir()}")
    return json.loads(path.read_text(encoding="utf-8"))


def json_schema_names() -> list[str]:
    return sorted(p.name[: -len(".json")] for p in schemas_dir().glob("mcaplace.*.json"))
