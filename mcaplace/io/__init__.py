"""Files and formats: the only code in mcaplace that knows MCAP, protobuf and JSON Schemas.

Its names (`open_recording`, `RecordingWriter`, ...) are imported when first used, so that the command line's
option checks (which need io.store's `is_url`) start without the MCAP and protobuf libraries.
"""

_NAMES = {"atomic_output": "atomic", "check_output": "atomic", "public": "atomic", "Frame": "reader",
          "Recording": "reader", "open_recording": "reader", "RecordingWriter": "writer"}
__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        import importlib

        return getattr(importlib.import_module(f"mcaplace.io.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'mcaplace.io' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
