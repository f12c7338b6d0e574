"""The scripts in tools/ that users run on their own data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from conftest import SAMPLE

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def test_shift_view_crops_one_side_and_keeps_the_size(tmp_path):
    source = tmp_path / "winter"
    source.mkdir()
    for p in sorted((SAMPLE / "winter").glob("*.png"))[:3]:
        (source / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "shifted"
    r = subprocess.run([sys.executable, str(TOOLS / "shift_view.py"), str(source), str(out), "--fraction", "0.25"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for p in sorted(source.iterdir()):
        original = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        shifted = cv2.imread(str(out / p.name), cv2.IMREAD_UNCHANGED)
        assert shifted.shape == original.shape
        cut = int(round(0.25 * original.shape[1]))
        expected = cv2.resize(original[:, cut:], original.shape[1::-1], interpolation=cv2.INTER_AREA)
        assert np.array_equal(shifted, expected)
    again = subprocess.run([sys.executable, str(TOOLS / "shift_view.py"), str(source), str(out)],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "shifted" in again.stderr and "Traceback" not in again.stderr
