"""Image payloads: decode any supported image message to numpy, and encode numpy frames to bytes."""

from __future__ import annotations

import base64
import json
import os

import cv2
import numpy as np
from google.protobuf.message import DecodeError

# OpenCV's own warnings about broken files would break the one-line error rule; we report them ourselves.
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

from mcaplace.io.schemas import CompressedImage, RawImage

# Schema names of the image messages mcaplace reads, by message family.
COMPRESSED_IMAGE_SCHEMAS = {"foxglove.CompressedImage", "sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}
RAW_IMAGE_SCHEMAS = {"foxglove.RawImage", "sensor_msgs/msg/Image", "sensor_msgs/Image"}
IMAGE_SCHEMAS = COMPRESSED_IMAGE_SCHEMAS | RAW_IMAGE_SCHEMAS

# encoding -> (dtype, channels, OpenCV conversion to BGR or None for single-channel)
_RAW_ENCODINGS = {
    "mono8": (np.uint8, 1, None), "8UC1": (np.uint8, 1, None),
    "mono16": (np.uint16, 1, None), "16UC1": (np.uint16, 1, None),
    "bgr8": (np.uint8, 3, None), "8UC3": (np.uint8, 3, None),
    "rgb8": (np.uint8, 3, cv2.COLOR_RGB2BGR),
    "bgra8": (np.uint8, 4, cv2.COLOR_BGRA2BGR), "rgba8": (np.uint8, 4, cv2.COLOR_RGBA2BGR),
    # Bayer mosaics: OpenCV names a pattern by its second row (as cv_bridge maps them).
    "bayer_rggb8": (np.uint8, 1, cv2.COLOR_BayerBG2BGR), "bayer_bggr8": (np.uint8, 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": (np.uint8, 1, cv2.COLOR_BayerGR2BGR), "bayer_grbg8": (np.uint8, 1, cv2.COLOR_BayerGB2BGR),
    "bayer_rggb16": (np.uint16, 1, cv2.COLOR_BayerBG2BGR), "bayer_bggr16": (np.uint16, 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg16": (np.uint16, 1, cv2.COLOR_BayerGR2BGR), "bayer_grbg16": (np.uint16, 1, cv2.COLOR_BayerGB2BGR),
    # YUV 4:2:2, two bytes a pixel: ROS's "yuv422" is UYVY; "yuyv"/"yuv422_yuy2" the other order.
    "yuv422": (np.uint8, 2, cv2.COLOR_YUV2BGR_UYVY), "uyvy": (np.uint8, 2, cv2.COLOR_YUV2BGR_UYVY),
    "yuyv": (np.uint8, 2, cv2.COLOR_YUV2BGR_YUYV), "yuv422_yuy2": (np.uint8, 2, cv2.COLOR_YUV2BGR_YUYV),
    "32FC1": (np.float32, 1, None),
}


class ImageDecodeError(ValueError):
    """The bytes of one image could not be decoded."""


# More pixels than any camera frame has (a 120-megapixel sensor is 1.2e8): a header claiming more is refused
# before decoding, so that a crafted 100000 x 100000 PNG cannot exhaust memory.
MAX_PIXELS = 1 << 27
# Decoded, an image may take what MAX_PIXELS of 8-bit colour take: a 16-bit or RGBA image has fewer pixels.
MAX_DECODED_BYTES = 3 * MAX_PIXELS
# An image file larger than that (with room for its metadata) holds no image mcaplace decodes: it is not
# read at all (a sparse file of gigabytes named .png).
MAX_FILE_BYTES = MAX_DECODED_BYTES + (16 << 20)
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # by colour type: grey, RGB, palette (decoded as RGB), grey+alpha, RGBA


def read_image_file(path) -> bytes:
    """An image file's bytes; OSError or ImageDecodeError for one too large to be an image."""
    size = os.stat(path).st_size
    if size > MAX_FILE_BYTES:
        raise ImageDecodeError(f"{size} bytes, more than an image of at most {MAX_PIXELS} pixels holds")
    with open(path, "rb") as f:
        return f.read(MAX_FILE_BYTES + 1)


def decoded_bytes(data: bytes) -> int | None:
    """What a PNG's or JPEG's pixels take decoded (width x height x channels x bytes a sample), from its
    header; None for other formats."""
    size = declared_size(data)
    if size is None:
        return None
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 26:
        depth, colour = data[24], data[25]
        return size[0] * size[1] * _PNG_CHANNELS.get(colour, 4) * (2 if depth == 16 else 1)
    return size[0] * size[1] * 3


def declared_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's or JPEG's header, without decoding; None for other formats."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 <= len(data) and data[i] == 0xFF:
            marker, length = data[i + 1], int.from_bytes(data[i + 2:i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
                return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
            i += 2 + length
    return None


def decode_image_bytes(data: bytes) -> np.ndarray:
    """Decode JPEG/PNG/... bytes to a uint8 (H, W) or (H, W, 3) BGR array; grey content stays 2-D."""
    if not data:
        raise ImageDecodeError("empty image data")
    size = declared_size(data)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise ImageDecodeError(f"the image claims {size[0]} x {size[1]} pixels, more than the {MAX_PIXELS} "
                               "a camera frame may have")
    decoded = decoded_bytes(data)
    if size is not None and decoded is not None and decoded > MAX_DECODED_BYTES:  # (decoded is known with size)
        raise ImageDecodeError(f"the image claims {size[0]} x {size[1]} pixels that take {decoded} bytes decoded, "
                               f"more than the {MAX_DECODED_BYTES} of a {MAX_PIXELS}-pixel colour frame")
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # OpenCV's own limits and damaged headers
        raise ImageDecodeError(f"not a decodable image ({str(exc).strip().splitlines()[-1]})") from None
    if image is None or image.size == 0:
        raise ImageDecodeError("not a decodable image")
    if image.shape[0] * image.shape[1] > MAX_PIXELS:  # other formats: refused after decoding, at least
        raise ImageDecodeError(f"the image has {image.shape[1]} x {image.shape[0]} pixels, more than {MAX_PIXELS}")
    return normalise_image(image)


def normalise_image(image: np.ndarray) -> np.ndarray:
    """To uint8, 2-D for one channel, BGR for colour; R=G=B images become 2-D (Nordland is such)."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        image = cv2.normalize(image.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and np.array_equal(image[:, :, 0], image[:, :, 1]) and np.array_equal(image[:, :, 1], image[:, :, 2]):
        image = np.ascontiguousarray(image[:, :, 0])
    return image


def decode_raw(width: int, height: int, encoding: str, step: int, data: bytes, big_endian: bool = False) -> np.ndarray:
    if encoding not in _RAW_ENCODINGS:
        raise ImageDecodeError(f"unsupported raw image encoding {encoding!r} (supported: "
                               f"{', '.join(sorted(_RAW_ENCODINGS))})")
    dtype, channels, conversion = _RAW_ENCODINGS[encoding]
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    step = step or row_bytes
    if width <= 0 or height <= 0 or step < row_bytes or len(data) < step * (height - 1) + row_bytes:
        raise ImageDecodeError(f"raw image of {len(data)} bytes does not fit {width}x{height} {encoding}, step {step}")
    buf = np.frombuffer(data, np.uint8, count=step * (height - 1) + row_bytes)
    rows = np.lib.stride_tricks.as_strided(buf, (height, row_bytes), (step, 1))
    image = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">" if big_endian else "<"))
    image = image.reshape(height, width, channels).astype(dtype)
    if conversion is not None:
        image = cv2.cvtColor(image[:, :, 0] if channels == 1 else image, conversion)
    return normalise_image(image)


def encode_image(image: np.ndarray, fmt: str = "png", jpeg_quality: int = 90) -> bytes:
    """Encode a numpy frame as PNG (lossless) or JPEG."""
    if fmt == "png":
        ok, buf = cv2.imencode(".png", image)
    elif fmt in ("jpeg", "jpg"):
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise ValueError(f"unknown image format {fmt!r}")
    if not ok:
        raise ImageDecodeError(f"could not encode image as {fmt}")
    return buf.tobytes()


def sniff_format(data: bytes) -> str | None:
    """'jpeg' or 'png' from the magic bytes, else None."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


def decode_image_message(schema_name: str, message_encoding: str, data: bytes, ros2_decode=None):
    """Decode one image message to (image, compressed bytes or None, format or None).

    The compressed bytes are returned as they are so that `convert` can pass them through unchanged.
    `ros2_decode` is the CDR decoder for the channel (from mcap_ros2) for ROS 2 messages.
    """
    if schema_name.startswith("foxglove."):
        if message_encoding == "json":
            obj = json.loads(data)
            if not isinstance(obj, dict):
                raise ImageDecodeError(f"a JSON {schema_name} message must be an object, not {type(obj).__name__}")
            payload = base64.b64decode(obj.get("data", ""))
            if schema_name == "foxglove.CompressedImage":
                return decode_image_bytes(payload), payload, _format_name(obj.get("format", ""), payload)
            image = decode_raw(int(obj.get("width", 0)), int(obj.get("height", 0)), obj.get("encoding", ""),
                               int(obj.get("step", 0)), payload)
            return image, None, None
        if message_encoding != "protobuf":
            raise ImageDecodeError(f"unsupported message encoding {message_encoding!r} for {schema_name}")
        try:
            msg = (CompressedImage if schema_name == "foxglove.CompressedImage" else RawImage).FromString(data)
        except DecodeError as exc:  # a damaged message is bad input, like a damaged image
            raise ImageDecodeError(f"damaged {schema_name} message ({exc})") from None
        if schema_name == "foxglove.CompressedImage":
            return decode_image_bytes(msg.data), msg.data, _format_name(msg.format, msg.data)
        return decode_raw(msg.width, msg.height, msg.encoding, msg.step, msg.data), None, None
    if ros2_decode is None:
        raise ImageDecodeError(f"no decoder for {schema_name} in {message_encoding}")
    msg = ros2_decode(data)
    if schema_name in COMPRESSED_IMAGE_SCHEMAS:
        payload = bytes(msg.data)
        return decode_image_bytes(payload), payload, _format_name(msg.format, payload)
    image = decode_raw(msg.width, msg.height, msg.encoding, msg.step, bytes(msg.data), bool(msg.is_bigendian))
    return image, None, None


def _format_name(declared: str, payload: bytes) -> str:
    # ROS 2 formats look like "bgr8; jpeg compressed bgr8"; trust the bytes over the text.
    return sniff_format(payload) or (declared.split(";")[-1].strip().split(" ")[0] if declared else "png")
