"""What the tests and the benchmarks share, importing no test framework (benchmarks/run.py runs in an
install without the test extra): ROS 2 message definitions and LMgist written the plain way."""

from __future__ import annotations

import numpy as np

from mcaplace.features.gist import gabor_filters, prefilter

HEADER = ("std_msgs/Header header\n")
DEFS = ("================================================================================\nMSG: std_msgs/Header\n"
        "builtin_interfaces/Time stamp\nstring frame_id\n"
        "================================================================================\nMSG: builtin_interfaces/Time\n"
        "int32 sec\nuint32 nanosec\n")
IMAGE_DEF = HEADER + "uint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n" + DEFS
POSE_DEF = (HEADER + "geometry_msgs/Pose pose\n" + DEFS
            + "================================================================================\nMSG: geometry_msgs/Pose\n"
              "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
              "================================================================================\nMSG: geometry_msgs/Point\n"
              "float64 x\nfloat64 y\nfloat64 z\n"
              "================================================================================\nMSG: geometry_msgs/Quaternion\n"
              "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")


def straightforward_gist(img: np.ndarray) -> np.ndarray:
    """LMgist written the plain way (full ifft2 per filter, loops over blocks): the definition, for checks."""
    x = img.astype(np.float64)
    x = x - x.min()
    x = 255 * x / x.max()
    x = prefilter(x[None])[0]
    p = np.pad(x, 32, mode="symmetric")
    F = np.fft.fft2(p)
    out = []
    for g in gabor_filters(*p.shape):
        r = np.abs(np.fft.ifft2(F * g))[32:80, 32:96]
        for cb in range(4):
            for rb in range(4):
                out.append(r[rb * 12:(rb + 1) * 12, cb * 16:(cb + 1) * 16].mean())
    return np.array(out)
