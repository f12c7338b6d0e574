"""Evaluation: metrics on hand-made cases, ground-truth sources, baselines, the layout, and `run`."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import pyarrow.parquet as pq

from conftest import SAMPLE, assert_bad_input
from mcaplace.evaluate import frames, baselines, ground_truth
from mcaplace.evaluate.metrics import figures, rank_sweep, threshold_sweep
from mcaplace.io import open_recording
from mcaplace.io.digest import content_hash
from mcaplace.resources import layout_path
from mcaplace.recognition.segmentation import segment_bounds

EYE = np.eye(4, dtype=bool)


def ranked(*answers):
    """Queries' ranked answers from (segment, score) tuples; [] = no coherent match."""
    return [list(a) for a in answers]


def test_perfect_and_all_wrong():
    perfect = ranked(*[[(q, 1.0), ((q + 1) % 4, 0.5)] for q in range(4)])
    f, curve = figures(perfect, EYE, "rank")
    assert f["recall_at_100p"] == 1.0 and f["recall_at_1"] == 1.0 and f["auc"] == 1.0
    assert curve.precision.tolist() == [1.0, 0.5]  # the second ranks are all wrong
    t, _ = figures(perfect, EYE, "threshold")
    assert t["recall_at_100p"] == 1.0 and t["best_f1"] == 1.0
    wrong = ranked(*[[((q + 1) % 4, 1.0)] for q in range(4)])
    for sweep in ("rank", "threshold"):
        f, _ = figures(wrong, EYE, sweep)
        assert f["recall_at_100p"] == 0.0 and f["auc"] == 0.0 and f["recall_at_1"] == 0.0


def test_no_coherent_match_is_not_a_false_positive():
    answers = ranked([(0, 0.9)], [], [(2, 0.8)], [])
    f, curve = figures(answers, EYE, "rank")
    assert f["no_match_fraction"] == 0.5
    assert f["recall_at_100p"] == 0.5  # two right, none wrong: precision 1 at recall 2/4
    assert curve.precision.tolist() == [1.0] and curve.recall.tolist() == [0.5]


def test_threshold_sweep_orders_by_score_and_ties_enter_together():
    answers = ranked([(0, 0.9)], [(0, 0.8)], [(2, 0.8)], [(3, 0.1)])
    c = threshold_sweep(answers, EYE)
    # 0.9: 1/1 right; 0.8: two more enter at once (one wrong); 0.1: the last, right.
    np.testing.assert_allclose(c.precision, [1.0, 2 / 3, 3 / 4])
    np.testing.assert_allclose(c.recall, [0.25, 0.5, 0.75])
    assert figures(answers, EYE, "threshold")[0]["recall_at_100p"] == 0.25


def test_sweeps_agree_on_single_answers_with_equal_scores():
    # One answer per query and one score for all: both sweeps have one point, the same.
    answers = ranked([(0, 0.5)], [(3, 0.5)], [(2, 0.5)], [(3, 0.5)])
    r, t = rank_sweep(answers, EYE), threshold_sweep(answers, EYE)
    np.testing.assert_allclose(r.precision, t.precision)
    np.testing.assert_allclose(r.recall, t.recall)


def test_tolerance_in_frames_and_segments():
    qb = rb = segment_bounds(10, 100)
    exact = ground_truth.by_index(qb, rb, 100)
    assert np.array_equal(exact, np.eye(10, dtype=bool))
    wide = ground_truth.by_index(qb, rb, 100, segment_tolerance=1)
    assert wide[3].tolist() == [False, False, True, True, True] + [False] * 5
    # Middle frame of segment 0 is 4; +-6 frames reach segment 1 (frames 10..19) but not segment 2.
    frames = ground_truth.by_index(qb, rb, 100, frame_tolerance=6)
    assert frames[0].tolist()[:3] == [True, True, False]
    f, _ = figures(ranked(*[[((q + 1) % 10, 1.0)] for q in range(10)]), wide, "rank")
    assert f["recall_at_1"] == 0.9  # off by one segment counts with tolerance 1 (but 9 -> 0 does not)


def test_table_and_position_ground_truth():
    qb, rb = segment_bounds(5, 50), segment_bounds(5, 50)
    mapping = {q: [49 - q] for q in range(50)}  # the query drove the route backwards
    T = ground_truth.by_table(mapping, qb, rb, 50)
    assert np.array_equal(T, np.eye(5, dtype=bool)[::-1])
    xy = np.stack([np.arange(50.0) * 10, np.zeros(50)], axis=1)
    P = ground_truth.by_position(xy, xy, "pose", qb, rb, metres=15)
    assert np.array_equal(P, np.eye(5, dtype=bool))
    lat = np.stack([64 + np.arange(50) * 0.001, np.full(50, 12.0)], axis=1)  # ~111 m apart
    G = ground_truth.by_position(lat, lat, "gps", qb, rb, metres=50)
    assert np.array_equal(G, np.eye(5, dtype=bool))


def test_baselines_find_a_shifted_copy():
    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(size=(120, 6)), axis=0)
    query = ref + rng.normal(scale=0.3, size=ref.shape)
    qb = rb = segment_bounds(12, 120)
    truth = np.eye(12, dtype=bool)
    ftruth = frames.truth_by_index(120, 120, 1)
    for method in (baselines.nearest_neighbour, baselines.seqslam):
        places, confidence = method(ref, query)
        assert places.shape == (120, 10) and confidence.shape == (120,)
        f, _ = frames.frame_figures(places, confidence, ftruth)
        assert f["recall_at_1"] >= 0.9, method.__name__
        f, _ = figures(baselines.by_vote(places[:, 0], confidence, qb, rb, 120), truth, "rank")
        assert f["recall_at_1"] >= 0.9, method.__name__
    # The baseline is the recogniser's own sequence search on contrast-enhanced distances.
    from mcaplace.recognition.sequence import best_places, local_contrast, sequence_scores
    D = -np.sqrt(((ref[:, None, :] - query[None, :, :]) ** 2).sum(-1))
    expect = best_places(sequence_scores(local_contrast(D, 10), 20), 10, 10)
    got = baselines.seqslam(ref, query, length=20)
    assert np.array_equal(got[0], expect[0]) and np.allclose(got[1], expect[2])


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_layout_names_only_topics_the_tool_writes(tmp_path, run_cli):
    layout = json.loads(layout_path().read_text())
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    named = set()
    for config in layout["configById"].values():
        text = json.dumps(config)
        named |= {m.split(".")[0] for m in re.findall(r'"(/[A-Za-z0-9_/]+(?:\.[A-Za-z_.]+)?)"', text)}
    named -= {"/move_base_simple/goal", "/clicked_point", "/initialpose"}  # the 3D panel's publish defaults
    out = tmp_path / "demo"
    r = run_cli("demo", "-o", out, "-q", "--jobs", "1")
    assert r.code == 0, r.err
    from mcaplace.recognition import training

    assert training._WORKER_X is None  # a fit in this process leaves no training matrix behind (issue #34)
    paper = tmp_path / "paper"
    r = run_cli("run", SAMPLE / "summer", SAMPLE / "winter", "-o", paper, "--config", "paper", "--scales", "10,20,40",
                "--grid", "coarse", "--fps", "1", "--gps", SAMPLE / "gps.csv", "--tolerance", "2", "--level", "segment",
                "-q")
    assert r.code == 0, r.err
    with open_recording(out / "report" / "report.mcap") as rec:
        written = set(rec.topics())
    with open_recording(paper / "report" / "report.mcap") as rec:
        added = set(rec.topics())
        meta = rec.metadata()["mcaplace.report"]
    with open_recording(paper / "matches.mcap") as rec:
        matched = set(rec.topics())
    # The demo's report carries the matches (self-contained); run's carries what evaluation adds, its
    # answer images and, from the matches, what its map needs (the route and the query's track): it opens
    # alone, and names the matches file it adds to.
    with open_recording(out / "matches.mcap") as rec:
        assert written > set(rec.topics()) and "/camera/image/compressed" in written
    assert added == {"/mcaplace/evaluation", "/mcaplace/evaluation/annotations", "/mcaplace/evaluation/image",
                     *(f"/mcaplace/evaluation/place_line/{o}" for o in ("correct", "wrong", "no_truth")),
                     "/mcaplace/log", "/mcaplace/report/pr_curves", "/mcaplace/report/ground_truth",
                     *(f"/mcaplace/report/score_matrix_{S}" for S in (10, 20, 40)),
                     "/mcaplace/basemap/route", "/mcaplace/evaluation/ground_truth", "/gps"}
    assert meta["matches"] == "matches.mcap" and meta["self_contained"] == "false"
    assert meta["matches_content_hash"] == content_hash(paper / "matches.mcap")
    # Not a second copy of the matches: the answer images at 64 px, not the query's frames and streams.
    assert (paper / "report" / "report.mcap").stat().st_size < 2.5 * (paper / "matches.mcap").stat().st_size
    assert named and named <= written | matched | added, named - written - matched - added
    panels = {k.split("!")[0] for k in layout["configById"]}
    assert {"Image", "Plot", "RosOut", "map"} <= panels
    # The demo's run outputs, and metrics.json's documented keys.
    for name in ("model.mcap", "matches.mcap", "reference.mcap", "mcaplace-layout.json"):
        assert (out / name).is_file()
    assert not (out / "query.mcap").exists()  # matches.mcap carries every channel of the converted query
    keys = {"recall_at_100p", "auc", "recall_at_1", "recall_at_5", "recall_at_10", "best_f1", "no_match_fraction",
            "sweep", "level"}
    # The default recogniser, judged frame by frame.
    report = out / "report"
    for name in ("metrics.json", "per_query.parquet", "pr_curves.parquet", "pr_curves.png", "ground_truth.png",
                 "report.mcap"):
        assert (report / name).is_file(), name
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["recogniser"] == "default" and metrics["ground_truth"]["level"] == "frame"
    for name in ("mcaplace", "nn", "seqslam"):
        assert keys <= set(metrics["methods"][name]) and metrics["methods"][name]["level"] == "frame", name
    assert metrics["methods"]["mcaplace"]["recall_at_1"] >= 0.95  # the sample: summer -> winter, +-2 frames
    table = pq.read_table(report / "per_query.parquet")
    assert table.num_rows == 300 and {"mcaplace_place", "mcaplace_correct", "mcaplace_error_metres"} <= set(table.column_names)
    # The paper's method, judged segment by segment as the paper does.
    report = paper / "report"
    for name in ("scores.parquet", "score_matrix_40.png"):
        assert (report / name).is_file(), name
    metrics = json.loads((report / "metrics.json").read_text())
    for name in ("multi", "multi/threshold", "single:10", "single:40", "nn", "seqslam", "seqslam/threshold"):
        assert keys <= set(metrics["methods"][name]), name
    assert metrics["methods"]["multi/threshold"]["sweep"] == "threshold"
    assert metrics["ground_truth"]["tolerance_frames"] == 2
    table = pq.read_table(report / "per_query.parquet")
    assert table.num_rows == 40 and "multi_correct" in table.column_names
    assert (report / "pr_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open_recording(report / "report.mcap") as rec:
        ev = [json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/evaluation"])]
    assert len(ev) == 300 and {e["outcome"] for e in ev} <= {"tp", "fp", "no_match", "no_truth"}
    # Rerunning into the same folder is refused without --overwrite, and nothing is lost.
    assert_bad_input(run_cli("demo", "-o", out), "exists", "--overwrite")
    assert (report / "metrics.json").is_file()


@pytest.mark.slow  # end to end, over 3 s: run by .ci/run (python -m pytest -m slow)
def test_run_from_image_folders_and_bad_ground_truth(tmp_path, run_cli):
    out = tmp_path / "run"
    r = run_cli("run", SAMPLE / "summer", SAMPLE / "winter", "-o", out, "--fps", "1", "--gps", SAMPLE / "gps.csv",
                "--scales", "10,20", "--grid", "coarse", "--ground-truth", "position", "--metres", "600", "-q")
    assert r.code == 0, r.err
    assert "mcaplace" in r.out and "R@100P" in r.out
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    assert metrics["ground_truth"]["source"] == "position" and metrics["ground_truth"]["tolerance_metres"] == 600
    bad = tmp_path / "gt.csv"
    bad.write_text("query,reference\n1,x\n")
    assert_bad_input(run_cli("evaluate", out / "matches.mcap", "-o", tmp_path / "rep", "--ground-truth", bad),
                     "gt.csv", "line 2")
    assert_bad_input(run_cli("evaluate", out / "model.mcap", "-o", tmp_path / "rep"), "model.mcap",
                     "not an mcaplace matches file")
    assert not (tmp_path / "rep").exists()


def test_skipped_frames_keep_their_index(tmp_path, run_cli):
    """Issue #20: a bad image skipped with --skip-bad must not shift every later frame against the index
    truth: frames keep their index in the source through conversion, training, matching and evaluation."""
    import json
    import shutil

    for season in ("summer", "winter"):
        shutil.copytree(SAMPLE / season, tmp_path / season)
    (tmp_path / "winter" / "0100.png").write_bytes(b"not a png")  # one unreadable query frame
    (tmp_path / "summer" / "0040.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")  # and one reference frame
    out = tmp_path / "out"
    r = run_cli("run", tmp_path / "summer", tmp_path / "winter", "-o", out, "--fps", "1", "--skip-bad",
                "--tolerance", "0", "-q")
    assert r.code == 0, r.err
    m = json.loads((out / "report" / "metrics.json").read_text())["methods"]["mcaplace"]
    # Renumbered, every frame after a skipped one would be judged a frame off (R@1 about 0.5).
    assert m["recall_at_1"] > 0.85, m
    table = pq.read_table(out / "report" / "per_query.parquet").to_pydict()
    assert len(table["frame_index"]) == 299


def test_no_pictures_gives_the_same_figures_without_pngs(tmp_path, run_cli, sample_default):
    """--no-pictures (a large batch's `pictures = false`): the same metrics and tables, no PNG, and
    report.mcap without the picture channels."""
    _, matches = sample_default
    with_, without = tmp_path / "with", tmp_path / "without"
    for out, extra in ((with_, ()), (without, ("--no-pictures",))):
        r = run_cli("evaluate", matches, "-o", out, "--no-baselines", "-q", *extra)
        assert r.code == 0, r.err
    assert (with_ / "metrics.json").read_text() == (without / "metrics.json").read_text()
    # Byte for byte: a frame with no place has NaN errors, and NaN equals nothing in Table.equals.
    assert (with_ / "per_query.parquet").read_bytes() == (without / "per_query.parquet").read_bytes()
    assert {p.name for p in with_.glob("*.png")} == {"pr_curves.png", "ground_truth.png"}
    assert not list(without.glob("*.png"))
    with open_recording(with_ / "report.mcap") as a, open_recording(without / "report.mcap") as b:
        pictures = {t for t in a.topics() if t.startswith("/mcaplace/report/")}
        assert pictures and set(b.topics()) == set(a.topics()) - pictures


def test_a_tolerance_beyond_any_route_is_refused(tmp_path, run_cli, sample_default):
    """--tolerance 10^18 is bad input, not an internal error while arrays of that size are made (#35)."""
    from conftest import assert_bad_input

    assert_bad_input(run_cli("evaluate", sample_default[1], "-o", tmp_path / "r", "--tolerance", str(10**18)),
                     "--tolerance", "at most")
