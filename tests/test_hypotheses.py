"""The default recogniser's hypothesis filter on queries unlike the reference, made from the bundled sample:
driven backwards, turning round, a clip from mid-route, a detour to a place the route never shows. The dense
place filter of 0.5 finds nothing driven backwards (R@1 0.000); these hold the mechanisms, the full figures
are the benchmark's (`benchmarks/run.py --only variants`)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import SAMPLE


def _frames(season: str) -> list[np.ndarray]:
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((SAMPLE / season).glob("*.png"))]


def _another_place(n: int) -> list[np.ndarray]:
    """A place no Nordland route shows: a smooth random texture passing sideways."""
    rng = np.random.default_rng(3)
    wall = cv2.GaussianBlur(rng.random((64, 4 * n + 64)).astype(np.float32), (0, 0), 3)
    wall = (255 * (wall - wall.min()) / np.ptp(wall)).astype(np.uint8)
    return [cv2.resize(wall[:, 4 * k:4 * k + 64], (64, 32)) for k in range(n)]


@pytest.fixture(scope="module")
def recognizer(sample_default):
    from mcaplace.api import PlaceRecognizer

    return PlaceRecognizer.load(sample_default[0])


@pytest.fixture(scope="module")
def winter():
    return _frames("winter")


def _query(winter, truth: np.ndarray) -> list[np.ndarray]:
    other = iter(_another_place(int((truth < 0).sum())))
    return [winter[t] if t >= 0 else next(other) for t in truth]


def _right(places, truth: np.ndarray) -> np.ndarray:
    return (places.frame >= 0) & (np.abs(places.frame - truth) <= 2)


def test_a_query_driven_backwards_is_followed_backwards(recognizer, winter):
    truth = np.arange(299, -1, -1)
    for online, floor in ((False, 0.95), (True, 0.85)):
        places = recognizer.match(_query(winter, truth), online=online)
        right = _right(places, truth)
        assert right.mean() >= floor, (online, right.mean())
        d = places.result.direction[right]
        assert (d != 1).all() and (d[3:] == -1).all(), d[:10]  # backward along the reference (none at first)


def test_a_query_that_turns_round_is_followed_both_ways(recognizer, winter):
    truth = np.concatenate([np.arange(50, 200), np.arange(199, 49, -1)])
    smoothed, online = recognizer.match(_query(winter, truth)), recognizer.match(_query(winter, truth), online=True)
    for half in (slice(0, 150), slice(150, 300)):
        assert _right(smoothed, truth)[half].mean() >= 0.95
        assert _right(online, truth)[half][30:].mean() >= 0.75  # after the turn has been seen
    d = smoothed.result.direction
    assert (d[10:140] == 1).all() and (d[160:290] == -1).all()


def test_a_query_at_three_or_four_times_the_pace_is_followed(recognizer, winter):
    """A query that skips frames (a lower frame rate, a faster drive) is followed up to 4x the reference's
    pace: with speeds up to 2.3x only, every answer here was wrong."""
    for step in (3, 4):
        for truth in (np.arange(0, 300, step), np.arange(299, -1, -step)):
            assert _right(recognizer.match(_query(winter, truth)), truth).mean() >= 0.9, (step, truth[0])
    for step in (2, 3, 4):  # online from the route's start (at 2x, the first right answer took 55 frames)
        truth = np.arange(0, 300, step)
        right = _right(recognizer.match(_query(winter, truth), online=True), truth)
        assert right[:10].any() and right[10:].mean() >= 0.9, (step, np.flatnonzero(right)[:5])


def test_a_query_at_a_fourteenth_of_the_pace_filmed_smoothly_is_followed(recognizer, winter):
    """A camera at many times the reference's frame rate (or a much slower drive), its frames cross-faded
    between the sample's: none changes from the one before as a moving frame does. Counted as moved once
    they changed enough since the last that moved (motion.SLOW), they are followed; before, smoothed R@1 was
    0.003 and 0.217 here, online 0.24 and 0.27."""
    for start in (20, 100):
        pos = np.arange(start, start + 50, 0.07)
        below = np.floor(pos).astype(np.int64)
        query = [cv2.addWeighted(winter[j], 1.0 - (p - j), winter[j + 1], p - j, 0.0) for p, j in zip(pos, below)]
        truth = np.rint(pos).astype(np.int64)
        assert _right(recognizer.match(query), truth).mean() >= 0.9, start  # (0.93 and 1.00)
        assert _right(recognizer.match(query, online=True), truth)[50:].mean() >= 0.8, start


def test_after_a_gap_in_the_recording_the_place_is_found_again(recognizer, winter):
    """A log paused for 600 s and resumed elsewhere on the route: the place before the gap is all but dropped
    (motion.GAP_KEEP), so the new one is found within 10 frames and the old one is not answered surely in
    between (without: after 21-53 frames, at confidence 0.99); resumed where it stood, it is right from the
    first frame."""
    for a, b, c in ((150, 220, 300), (150, 40, 120), (200, 60, 150), (150, 150, 300)):
        truth = np.r_[np.arange(0, a), np.arange(b, c)]
        times = (np.arange(len(truth)) + np.where(np.arange(len(truth)) >= a, 600, 0)) * 1_000_000_000
        places = recognizer.match(_query(winter, truth), times=times, online=True)
        right = _right(places, truth)[a:]
        first = int(np.flatnonzero(right)[0])
        assert first <= 10 and places.confidence[a:a + first].max(initial=0.0) <= 0.1, (b, first)
        assert right[10:].mean() >= 0.85 and (b != a or first == 0), (b, right[:20])


def test_a_clip_from_mid_route_is_found_without_a_warm_up(recognizer, winter):
    truth = np.arange(100, 200)
    smoothed, online = recognizer.match(_query(winter, truth)), recognizer.match(_query(winter, truth), online=True)
    assert _right(smoothed, truth).mean() >= 0.98
    right = _right(online, truth)
    # 0.5's filter, started at the route's first place, needed the query's statistics and a long run-in.
    assert right[:15].any() and right[20:].mean() >= 0.95, np.flatnonzero(right)[:5]


def test_a_query_that_starts_standing_still_is_found_when_it_moves(recognizer, winter):
    """A stop says nothing new of the query's feature statistics: a robot's log that starts with a minute
    at its first place must not take that one view for its spread (online, it then matched nothing until
    it had driven about as long again)."""
    for start in (150, 200):
        truth = np.concatenate([np.full(150, start), np.arange(start, start + 80)])
        right = _right(recognizer.match(_query(winter, truth), online=True), truth)[150:]
        # Found within 10 frames of moving (when the stop counted: after 47 frames from 150, not in 80 from 200).
        assert right[:10].any() and right[20:].mean() >= 0.9, (start, np.flatnonzero(right)[:5])


def test_the_route_is_followed_to_its_ends(recognizer, winter):
    """A window stays flush with an end of the route: kept short of it, its mass flowed out of its last
    cells while the route went on (the sample's last frames were answered at a wrong place)."""
    for truth in (np.arange(200, 300), np.arange(120, -1, -1)):
        places = recognizer.match(_query(winter, truth), online=True)
        end = slice(-8, None)
        assert _right(places, truth)[end].all(), (truth[end], places.frame[end], places.confidence[end])
        assert (places.confidence[end] > 0.5).all(), places.confidence[end]


def test_a_detour_is_not_on_the_route_and_the_route_is_found_again(recognizer, winter):
    truth = np.concatenate([np.arange(40, 150), np.full(60, -1), np.arange(150, 300)])
    off = np.flatnonzero(truth < 0)
    for online in (False, True):
        places = recognizer.match(_query(winter, truth), online=online)
        f = places.frame
        # Found out within `late` frames of leaving (online, the filter carries on along the route until
        # the detour's evidence outweighs its confidence: about 35 frames here, the target is 10).
        late = 45 if online else 15
        assert (f[off[late:-10]] < 0).all(), (online, f[off])
        # Elsewhere is the likeliest of the places held, the route's other places and elsewhere.
        assert places.not_on_route[off[late:-10]].min() > 0.4
        # Found again (online, 40 frames after rejoining here, where a clip's first answer takes as long:
        # the target is 10), and kept.
        back = _right(places, truth)[off[-1] + 1:]
        assert back[:45].any() and back[45:].mean() >= 0.9, (online, np.flatnonzero(back)[:5])


def test_a_model_with_damaged_statistics_or_index_is_refused(tmp_path, sample_default, sample_winter, run_cli):
    """What the hypothesis filter reads of a model (each SVM's statistics, the candidate index) is checked
    on load: NaN, the wrong size, lists naming no centroid, or missing are refused (exit 2, one line)."""
    import json

    from conftest import assert_bad_input
    from mcaplace.io import open_recording
    from mcaplace.io.arrays import npz_bytes, read_npz
    from mcaplace.io.writer import RecordingWriter, dumps

    with open_recording(sample_default[0]) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    desc, arrays = json.loads(att["model.json"]), read_npz(att["arrays.npz"], 1 << 30)
    spread = arrays["scale0_svm_spread"]

    def described(a):
        return {**desc, "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in sorted(a.items())}}

    cases = {
        "nan": {**arrays, "scale0_svm_mean": np.full_like(spread, np.nan)},
        "short": {**arrays, "scale0_svm_spread": spread[:-1]},
        "negative": {**arrays, "scale0_svm_spread": -spread},
        "index": {**arrays, "index_centroids": np.zeros((4, arrays["index_centroids"].shape[1]), np.float32)},
        "missing": {k: v for k, v in arrays.items() if k != "scale0_svm_mean"},
    }
    words = {"nan": "NaN", "short": "scale0_svm_spread", "negative": "spread", "index": "index_centroids",
             "missing": "scale0_svm_mean"}
    for name, a in cases.items():
        p = tmp_path / f"{name}.mcap"
        with RecordingWriter(p) as w:
            w.attach("model.json", "application/json", dumps(described(a)))
            w.attach("arrays.npz", "application/x-npz", npz_bytes(a))
        assert_bad_input(run_cli("match", p, sample_winter, "-o", tmp_path / "o.mcap"), f"{name}.mcap", words[name])
    assert not (tmp_path / "o.mcap").exists()


def test_a_model_of_0_5_still_matches_with_its_dense_filter(tmp_path, sample_default, sample_winter, run_cli):
    """A default model of mcaplace 0.5 (format 3: no statistics, no index, decide = filter) loads and runs
    the dense place filter it was trained for."""
    import json

    from mcaplace.io import open_recording
    from mcaplace.io.arrays import npz_bytes, read_npz
    from mcaplace.io.writer import RecordingWriter, dumps

    with open_recording(sample_default[0]) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    desc, arrays = json.loads(att["model.json"]), read_npz(att["arrays.npz"], 1 << 30)
    old = {k: v for k, v in arrays.items() if not (k.startswith("index_") or k.endswith(("svm_mean", "svm_spread")))}
    params = {k: v for k, v in desc["params"].items() if not k.startswith("track") and k != "share"}
    old_desc = {**desc, "format_version": 3, "params": {**params, "decide": "filter"},
                "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in sorted(old.items())}}
    p = tmp_path / "v3.mcap"
    with RecordingWriter(p) as w:
        w.attach("model.json", "application/json", dumps(old_desc))
        w.attach("arrays.npz", "application/x-npz", npz_bytes(old))
    r = run_cli("match", p, sample_winter, "-o", tmp_path / "m.mcap", "-q")
    assert r.code == 0, r.err
    with open_recording(tmp_path / "m.mcap") as rec:
        places = np.array([json.loads(m.data)["place_frame"] for _, _, m in rec.iter_messages(["/mcaplace/match"])])
    assert np.mean(np.abs(places - np.arange(300)) <= 2) > 0.9


def test_not_on_this_route_only_where_elsewhere_is_the_likeliest():
    """A frame's answer is its best held place unless elsewhere is likelier than both the places held and the
    route's places no hypothesis follows: a query that has just started is on the route, at places not yet
    followed, and gets its best place at the confidence it has (issue #32: clips were "not on this route"
    for 20-50 frames while their best place was right)."""
    from mcaplace.recognition.tracker import Answer

    def answer(elsewhere, unfollowed):
        return Answer(np.array([7]), np.array([0.01]), elsewhere, 1, 3, [], unfollowed)

    assert answer(0.13, 0.85).on_route          # just started: mostly unfollowed, a little elsewhere
    assert not answer(0.46, 0.10).on_route      # elsewhere above the places held (0.44)
    assert not answer(0.40, 0.35).on_route      # elsewhere above the held (0.25) and the unfollowed
    assert answer(0.49, 0.0).on_route and not answer(0.5, 0.0).on_route  # the dense filter: elsewhere < 0.5
    assert not Answer(np.array([-1]), np.array([0.0]), 0.1, 0, 0, [], 0.0).on_route  # nothing held


def test_the_likeliest_cells_are_kept_when_many_tie():
    """A batch keeps each frame's likeliest cells of the reversed pass; new windows hold the pool's density on
    several cells, so many tie: the ties take only the places the likelier cells leave (taken in order of
    cell, they pushed the likeliest out, and a frame of a station was answered 3 frames back at 1.00)."""
    from mcaplace.recognition import posterior

    cells = np.arange(10)
    forward = np.array([1.0, 1, 1, 1, 1, 5, 1, 1, 6, 1])
    n = posterior.top(cells, forward, np.zeros(10), 10, 3)
    assert n == 3 and cells[:n].tolist() == [0, 5, 8] and forward[:n].tolist() == [1.0, 5.0, 6.0]
