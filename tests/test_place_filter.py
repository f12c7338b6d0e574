"""The place filter (mcaplace.recognition.place_filter) on evidence made in the test: it follows a query at
another speed and through stops, says "not on this route" for a place the reference never saw, and its online
answers use only the frames before them."""

from __future__ import annotations

import numpy as np

from mcaplace.recognisers import DENSE
from mcaplace.recognition.motion import SPEEDS, motion, visual_progress
from mcaplace.recognition.place_filter import PlaceFilter

SETTINGS = DENSE  # the dense place filter of 0.5 (--decision filter)


def _evidence(truth: np.ndarray, n_ref: int, strength: float, seed: int = 0) -> np.ndarray:
    """Noisy standardised evidence with a bump at each query frame's true place (-1: none)."""
    rng = np.random.default_rng(seed)
    E = rng.standard_normal((n_ref, len(truth))).astype(np.float32)
    for q, r in enumerate(truth):
        if r >= 0:
            E[max(0, r - 1):r + 2, q] += strength
    return E


def _run(E, steps_kind, n_ref, query_d=None, ref_d=None, online=False, progress=None, ref_progress=None):
    n = E.shape[1]
    move = motion(steps_kind, SPEEDS[steps_kind], np.arange(n) * 10**9, np.arange(n_ref) * 10**9, query_d, ref_d,
                  progress, ref_progress)
    return PlaceFilter(n_ref, move, SETTINGS).run(lambda lo, hi: E[:, lo:hi], n, online, block=64, novelty=progress)


def test_follows_a_faster_query_with_stops_by_distance():
    n_ref = 600
    truth = np.concatenate([np.arange(0, 200, 1.5).astype(int), np.full(40, 200), np.arange(200, 590, 1.3).astype(int)])
    E = _evidence(truth, n_ref, 2.5)
    ref_d = np.arange(n_ref) * 10.0
    for online in (False, True):
        out = _run(E, "distance", n_ref, ref_d[truth], ref_d, online)
        ok = np.abs(out.place - truth) <= 2
        assert ok.mean() > (0.95 if not online else 0.9), (online, ok.mean())
        assert ((out.confidence >= 0) & (out.confidence <= 1)).all()


def test_follows_by_the_frames_own_change():
    n_ref = 500
    truth = np.concatenate([np.arange(0, 150, 1.5).astype(int), np.full(30, 150), np.arange(150, 480).astype(int)])
    E = _evidence(truth, n_ref, 2.5, seed=1)
    rng = np.random.default_rng(2)
    ref_features = rng.standard_normal((n_ref, 8))
    query_features = ref_features[truth] + 0.01 * rng.standard_normal((len(truth), 8))
    progress, scale = visual_progress(query_features)
    ref_progress, _ = visual_progress(ref_features)
    assert (progress[101:130] < 0.1).all() and progress[1:100].min() > 0.9  # the stop, and moving frames
    out = _run(E, "frames", n_ref, progress=progress, ref_progress=ref_progress)
    assert (np.abs(out.place - truth) <= 2).mean() > 0.93


def test_a_place_the_reference_never_saw_is_not_on_the_route():
    n_ref = 400
    truth = np.concatenate([np.arange(0, 150), np.full(150, -1)])
    E = _evidence(truth, n_ref, 3.0, seed=4)
    out = _run(E, "frames", n_ref)
    assert (out.place[:150] >= 0).mean() > 0.95 and (out.place[170:] < 0).mean() > 0.95
    assert out.elsewhere[200:].min() > 0.5 and out.elsewhere[20:140].max() < 0.5
    assert (out.confidence[out.place < 0] == 0).all()


def test_online_answers_do_not_look_ahead():
    n_ref = 300
    truth = np.arange(0, 200)
    E = _evidence(truth, n_ref, 2.0, seed=5)
    changed = E.copy()
    changed[:, 120:] = np.random.default_rng(9).standard_normal((n_ref, 80))
    a, b = _run(E, "frames", n_ref, online=True), _run(changed, "frames", n_ref, online=True)
    assert np.array_equal(a.place[:120], b.place[:120]) and np.allclose(a.confidence[:120], b.confidence[:120])
    smooth_a, smooth_b = _run(E, "frames", n_ref), _run(changed, "frames", n_ref)
    assert not np.allclose(smooth_a.confidence[:120], smooth_b.confidence[:120])  # smoothing does look ahead


def test_the_backward_step_is_the_adjoint_of_the_forward_step():
    """Smoothing is only right if _retrodict is exactly the transpose of _predict, skips and stops included."""
    from mcaplace.recognition.place_filter import _predict, _retrodict, _targets

    rng = np.random.default_rng(0)
    n_v, n_c = 3, 40
    ref_still = rng.random(n_c) < 0.3
    moving, moving_index = np.flatnonzero(~ref_still), np.cumsum(~ref_still) - 1
    prior, p = np.array([0.2, 0.5, 0.3]), np.array([0.01, 0.02, 0.1, 0.03, 0.04, 0.05])
    for still in (False, True):
        ti, tj, tw = np.empty((n_v, n_c), np.int64), np.empty((n_v, n_c), np.int64), np.empty((n_v, n_c))
        _targets(np.array([0, 1, 3]), still, np.r_[ref_still[1:], False], moving_index, moving, 0.5, ti, tj, tw)
        a, b = rng.random((n_v, n_c)), rng.random((n_v, n_c))
        x, xe = _predict(a, 0.3, ti, tj, tw, 0.1, p, prior)
        y, ye = _retrodict(b, 0.7, ti, tj, tw, 0.1, p, prior)
        assert np.isclose((x * b).sum() + xe * 0.7, (a * y).sum() + 0.3 * ye)


def test_passes_a_stop_of_the_reference_that_the_query_did_not_make():
    """The reference stood still for 40 frames; the query drove through: the filter skips those frames."""
    n_ref = 400
    ref_truth = np.concatenate([np.arange(150), np.full(40, 150), np.arange(151, 361)])  # reference place per frame
    rng = np.random.default_rng(3)
    places = rng.standard_normal((361, 8))
    ref_features = places[ref_truth] + 0.001 * rng.standard_normal((n_ref, 8))
    query_place = np.arange(361)
    # The query frame at place p is the reference's first frame showing it.
    first = {int(p): int(np.flatnonzero(ref_truth == p)[0]) for p in query_place}
    truth = np.array([first[int(p)] for p in query_place])
    E = _evidence(truth, n_ref, 2.5, seed=6)
    ref_progress, _ = visual_progress(ref_features)
    assert (ref_progress[151:190] == 0).all()
    for online in (False, True):
        move = motion("frames", SPEEDS["frames"], np.arange(361) * 10**9, np.arange(n_ref) * 10**9, None, None,
                      np.ones(361), ref_progress)
        out = PlaceFilter(n_ref, move, SETTINGS).run(lambda lo, hi: E[:, lo:hi], 361, online, block=64)
        after = slice(160, 361)
        assert (np.abs(out.place[after] - truth[after]) <= 2).mean() > 0.9, online


def test_distance_grid_with_gaps_and_stops():
    """By distance: a reference with a stop (frames at one distance) and a jump; a query at 1.3x with a stop."""
    n_ref = 500
    ref_d = np.concatenate([np.arange(200) * 10.0, np.full(30, 1990.0), 2600 + np.arange(270) * 10.0])
    move = motion("distance", SPEEDS["distance"], np.arange(10) * 10**9, np.arange(n_ref) * 10**9,
                  np.arange(10) * 13.0, ref_d)
    assert move.cells[0] == 0 and np.all(np.diff(move.cells) >= 0)
    assert len(set(move.cells[199:230])) == 1  # the stop is one cell
    assert 4 < move.cells[230] - move.cells[229] <= 64  # the jump leaves cells no frame fell in (at most 64)
    truth = np.concatenate([np.arange(0, 199, 1.3).astype(int), np.full(20, 199), np.arange(230, 500, 1.3).astype(int)])
    E = _evidence(truth, n_ref, 2.5, seed=7)
    out = _run(E, "distance", n_ref, ref_d[truth], ref_d)
    ok = np.abs(out.place - truth) <= 2
    # In the stop any of the reference's 31 frames at that distance is the same place.
    same = (out.place >= 199) & (out.place < 230) & (truth == 199)
    assert (ok | same).mean() > 0.95


def test_a_glitch_in_the_reference_distance():
    """A reference whose distance jumps by far more than its route (a GPS glitch): the jump counts as a few
    frames, the grid stays small, and a query driving the route still follows it."""
    n_ref = 300
    ref_d = np.arange(n_ref) * 10.0
    ref_d[150:] += 1e7  # a 10,000 km jump
    truth = np.arange(0, 290)
    query_d = ref_d[truth]
    move = motion("distance", SPEEDS["distance"], np.arange(len(truth)) * 10**9, np.arange(n_ref) * 10**9,
                  query_d, ref_d)
    assert move.n_cells <= 4 * n_ref + 64 + 1
    out = _run(_evidence(truth, n_ref, 2.5, seed=8), "distance", n_ref, query_d, ref_d)
    assert (np.abs(out.place - truth) <= 2).mean() > 0.9
