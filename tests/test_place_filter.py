"""The place filter (mcaplace.recognition.place_filter) on evidence made in the test: it follows a query at
another speed and through stops, says "not on this route" for a place the reference never saw, and its online
answers use only the frames before them."""

from __future__ import annotations

import numpy as np

from mcaplace.confs import RECOGNISERS
from mcaplace.recognition.place_filter import SPEEDS, FilterSettings, PlaceFilter, motion, visual_progress

SETTINGS = FilterSettings.from_params(RECOGNISERS["default"]["filter"])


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
