"""The only code in mcaplace that knows MCAP, protobuf and JSON Schemas."""

from mcaplace.io.atomic import atomic_output, check_output, public
from mcaplace.io.reader import Frame, Recording, open_recording
from mcaplace.io.writer import RecordingWriter

__all__ = ["Frame", "Recording", "RecordingWriter", "atomic_output", "check_output", "public", "open_recording"]
