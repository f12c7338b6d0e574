"""The scripts in tools/ that users run on their own data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from conftest import SAMPLE

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _winter(tmp_path: Path, n: int) -> Path:
    """The sample's first n winter frames in a folder of their own."""
    source = tmp_path / "winter"
    source.mkdir()
    for p in sorted((SAMPLE / "winter").glob("*.png"))[:n]:
        (source / p.name).write_bytes(p.read_bytes())
    return source


def test_shift_view_crops_one_side_and_keeps_the_size(tmp_path):
    source = _winter(tmp_path, 3)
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


def test_speed_variant_writes_frames_truth_and_positions(tmp_path):
    source = _winter(tmp_path, 12)
    gps = tmp_path / "gps.csv"
    gps.write_text("frame_index,latitude,longitude\n" + "".join(f"{i},{60 + i / 1000},{10 + i / 1000}\n" for i in range(12)))
    out = tmp_path / "fast"
    r = subprocess.run([sys.executable, str(TOOLS / "speed_variant.py"), str(source), str(out), "--factor", "1.5",
                        "--gps", str(gps)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    truth = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1, dtype=int)
    assert truth[:, 1].tolist() == [0, 1, 3, 4, 6, 7, 9, 10] and truth[:, 0].tolist() == list(range(8))
    frames = sorted(out.glob("*.png"))
    originals = sorted(source.glob("*.png"))
    assert [f.read_bytes() for f in frames] == [originals[j].read_bytes() for j in truth[:, 1]]
    rows = np.loadtxt(out / "gps.csv", delimiter=",", skiprows=1)
    assert rows[:, 0].tolist() == list(range(8)) and np.allclose(rows[:, 1], 60 + truth[:, 1] / 1000)
    sys.path.insert(0, str(TOOLS))
    from speed_variant import profile
    a, b = profile(300, seed=3), profile(300, seed=3)
    assert np.array_equal(a, b) and (np.diff(a) >= 0).all() and (np.diff(a) == 0).sum() > 20  # stops
    bad = subprocess.run([sys.executable, str(TOOLS / "speed_variant.py"), str(source), str(out), "--factor", "2"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_speed_variant_blends_the_frames_between_when_slower(tmp_path):
    """--blend: a quarter of the pace filmed smoothly, each new frame the cross-fade of the source frames
    either side, its truth the nearer one."""
    source = _winter(tmp_path, 4)
    out = tmp_path / "quarter"
    r = _run_tool("speed_variant.py", source, out, "--factor", "0.25", "--blend")
    assert r.returncode == 0, r.stderr
    assert _truth(out)[:, 1].tolist() == [0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3]  # the nearer, halves up
    originals = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(source.glob("*.png"))]
    frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(out.glob("*.png"))]
    assert np.array_equal(frames[4], originals[1]) and np.array_equal(frames[12], originals[3])
    assert np.array_equal(frames[5], cv2.addWeighted(originals[1], 0.75, originals[2], 0.25, 0.0))
    bad = _run_tool("speed_variant.py", source, tmp_path / "bad", "--factor", "2", "--blend")
    assert bad.returncode == 2 and "--blend" in bad.stderr and not (tmp_path / "bad").exists()


def _run_tool(name: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOLS / name), *map(str, args)], capture_output=True, text=True,
                          timeout=60)


def _truth(folder: Path) -> np.ndarray:
    return np.loadtxt(folder / "truth.csv", delimiter=",", skiprows=1, dtype=int).reshape(-1, 2)


def test_speed_variant_reverses_turns_clips_and_detours(tmp_path):
    """Queries unlike the reference (issue #32): backwards, turning round, a clip, a detour to another
    folder's frames (no truth for them, listed in offroute.csv)."""
    source = _winter(tmp_path, 12)
    other = tmp_path / "other"
    other.mkdir()
    for p in sorted((SAMPLE / "summer").glob("*.png"))[200:210]:
        (other / p.name).write_bytes(p.read_bytes())
    cases = {"back": (["--factor", "1", "--reverse"], list(range(11, -1, -1))),
             "turn": (["--factor", "1", "--turn", "5"], [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0]),
             "clip": (["--factor", "1", "--clip", "3:4"], [3, 4, 5, 6]),
             "jump": (["--factor", "1", "--jump", "3:8", "--pause", "3:600"], [0, 1, 2, 3, 8, 9, 10, 11])}
    for name, (args, want) in cases.items():
        r = _run_tool("speed_variant.py", source, tmp_path / name, *args)
        assert r.returncode == 0, r.stderr
        truth = _truth(tmp_path / name)
        assert truth[:, 1].tolist() == want and truth[:, 0].tolist() == list(range(len(want)))
    times = np.loadtxt(tmp_path / "jump" / "times.csv", delimiter=",", skiprows=1)
    assert times[:, 0].tolist() == list(range(8)) and times[:, 1].tolist() == [0, 1, 2, 3, 604, 605, 606, 607]
    assert not (tmp_path / "clip" / "times.csv").exists()
    r = _run_tool("speed_variant.py", source, tmp_path / "detour", "--factor", "1", "--detour", f"3:{other}:2:5")
    assert r.returncode == 0, r.stderr
    truth = _truth(tmp_path / "detour")
    assert truth[:, 0].tolist() == [0, 1, 2, 3] + list(range(9, 17)) and truth[:, 1].tolist() == list(range(12))
    off = np.loadtxt(tmp_path / "detour" / "offroute.csv", delimiter=",", skiprows=1, dtype=int).tolist()
    assert off == [4, 5, 6, 7, 8]
    frames = sorted((tmp_path / "detour").glob("*.png"))
    assert frames[4].read_bytes() == sorted(other.glob("*.png"))[2].read_bytes()
    for args in (["--detour", "3:nowhere"], ["--pause", "11:60"], ["--jump", "3"], ["--jump", "3:12"]):
        bad = _run_tool("speed_variant.py", source, tmp_path / "bad", "--factor", "1", *args)
        assert bad.returncode == 2 and "Traceback" not in bad.stderr and not (tmp_path / "bad").exists(), args


def test_long_route_copies_differ_and_name_their_source_frames(tmp_path):
    source = _winter(tmp_path, 20)
    r = _run_tool("long_route.py", source, tmp_path / "long", "--copies", "3", "--seed", "1")
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(tmp_path / "long" / "frames.csv", delimiter=",", skiprows=1, dtype=int).reshape(-1, 3)
    frames = sorted((tmp_path / "long").glob("*.png"))
    assert len(frames) == len(rows) and 48 <= len(rows) <= 60  # up to 8 % of each copy dropped
    assert rows[:, 0].tolist() == list(range(len(rows))) and set(rows[:, 1]) == {0, 1, 2}
    first = cv2.imread(str(frames[0]), cv2.IMREAD_GRAYSCALE)
    again = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f, (_, _, j) in zip(frames, rows) if j == rows[0, 2]][1:]
    assert again and all(img.shape == first.shape and not np.array_equal(img, first) for img in again)
