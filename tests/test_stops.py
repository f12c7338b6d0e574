"""Stops of the reference that hold a blip (a passer-by, a door: frames that changed within a stop): the
hypothesis filter follows a query standing still through the whole stop, not only up to the blip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import SAMPLE
from mcaplace.recognition.motion import bridged, visual_progress


def _frames(season: str) -> list[np.ndarray]:
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((SAMPLE / season).glob("*.png"))]


def test_blips_within_a_stop_are_part_of_it():
    # 1: still. Moving runs: one at the start (kept), two frames between stops (bridged), three (kept).
    s = np.array([0, 1, 1, 0, 0, 1, 1, 1, 0, 0, 0, 1, 1], bool)
    assert bridged(s, 2).astype(int).tolist() == [0, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 1, 1]
    assert bridged(s, 0).tolist() == s.tolist()
    # A run at the end is kept: nothing says the reference stopped again.
    assert bridged(np.array([1, 0, 0, 1, 1, 0], bool), 2).astype(int).tolist() == [1, 1, 1, 1, 1, 0]


@pytest.mark.timeout(300)
def test_a_query_standing_still_follows_a_stop_with_a_blip_to_its_end():
    """The reference stood still 40 frames, with someone passing its camera in one of them, 8 frames in;
    the query stood as long, with no one passing. Standing still, the place passes the reference's still
    frames one a frame (both stood as long). Before the bridge the blip stopped that: online the query
    drove on 32 frames behind its place, then 3-5 behind (5 of the 20 frames after the stop right), and
    smoothed 8 of the stop's 40 frames were right."""
    from mcaplace.api import PlaceRecognizer

    summer, winter = _frames("summer"), _frames("winter")
    stop, length, blip = 150, 40, 8
    passer = summer[stop].copy()
    passer[4:28, 20:36] = 255 - passer[4:28, 20:36]
    held = [summer[stop]] * length
    held[blip] = passer
    reference = summer[:stop] + held + summer[stop + 1:]
    moved, _ = visual_progress(np.stack([f.astype(np.float64).ravel() for f in reference]))
    assert moved[stop:stop + length].tolist() == [1] + [0] * (blip - 1) + [1, 1] + [0] * (length - blip - 2)
    query = winter[:stop] + [winter[stop]] * length + winter[stop + 1:]
    truth = np.arange(len(query))  # both stood as long: the same frame
    recognizer = PlaceRecognizer().fit(reference)
    after = slice(stop + length, stop + length + 20)
    for online in (True, False):
        places = recognizer.match(query, online=online)
        right = (places.frame >= 0) & (np.abs(places.frame - truth) <= 2)
        assert right[after].mean() >= 0.9, (online, places.frame[after])
        assert right[stop + blip + 4:stop + length].mean() >= 0.9, (online, places.frame[stop:stop + length])


def test_a_slow_query_moves_and_a_standing_one_with_drifting_light_does_not():
    """With `slow` (the hypothesis filter's), a frame has moved once it changed by SLOW of the scale since
    the last frame that moved, within SLOW_FRAMES frames: a query changing a twentieth of a moving frame a
    frame moves every few frames; one standing still while its light drifts (a fiftieth a frame, one way)
    never does, and neither does one of noise alone."""
    from mcaplace.recognition.motion import SLOW, SLOW_FRAMES

    rng = np.random.default_rng(0)
    direction = rng.normal(size=16)
    direction /= np.linalg.norm(direction)
    ramp = np.arange(200)[:, None] * 0.05 * direction[None, :]
    moved, _ = visual_progress(ramp, scale=1.0, slow=SLOW)
    assert moved[1:].sum() > 200 * 0.05 / SLOW * 0.8 and visual_progress(ramp, scale=1.0)[0][1:].sum() == 0
    drift = np.arange(200)[:, None] * 0.02 * direction[None, :] + rng.normal(scale=0.002, size=(200, 16))
    assert 0.02 * SLOW_FRAMES < SLOW and visual_progress(drift, scale=1.0, slow=SLOW)[0][1:].sum() == 0
    noise = rng.normal(scale=0.01, size=(200, 16))
    assert visual_progress(noise, scale=1.0, slow=SLOW)[0][1:].sum() == 0


def test_a_gap_is_an_interval_many_times_the_usual_one():
    """motion.Gaps: jitter and a dropped frame or two are no gap; a pause of GAP intervals is, either way
    along the times (a batch's reversed pass negates them), and it does not become the usual interval."""
    from mcaplace.recognition.motion import GAP, Gaps

    rng = np.random.default_rng(1)
    steps = np.full(100, 100_000_000) + rng.integers(-20_000_000, 20_000_000, 100)  # 10 a second, jittered
    steps[30] *= 3  # two frames dropped
    steps[60] = int(GAP * 1.5 * 100_000_000)  # a pause
    steps[61] = int(GAP * 1.5 * 100_000_000)  # and another straight after
    times = np.cumsum(steps)
    for order in (times, -times[::-1]):
        gaps = Gaps()
        found = [t for t, time in enumerate(order) if gaps(int(time))]
        assert found == ([60, 61] if order is times else [39, 40]), found
