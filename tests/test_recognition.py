"""Segmentation, SVM arrays, multi-scale verification, the model format, train and match end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jsonschema
import numpy as np
import pytest
from sklearn.model_selection import GridSearchCV
from sklearn.svm import SVC

from conftest import SAMPLE, assert_bad_input
from mcaplace.recognition import smo
from mcaplace.io import open_recording
from mcaplace.io.arrays import npz_bytes, read_npz
from mcaplace.outputs.modelfile import read_model
from mcaplace.io.schemas import json_schema
from mcaplace.recognition.segmentation import (SegmentationError, containing_segment, ladder, overlap_matrix, segment_bounds,
                                   segment_of_frames)
from mcaplace.recognition.svm_array import SVMArray, cv_folds, grid_search, squared_distances, train_segment_svm
from mcaplace.recognition.verification import verify


# -- segmentation ---------------------------------------------------------------------------------------
def test_segment_by_frames_time_and_distance():
    np.testing.assert_array_equal(segment_bounds(3, 10), [0, 3, 7, 10])
    times = np.array([0, 1, 2, 3, 10, 11, 12, 13, 14, 20]) * 10**9  # a pause between frames 3 and 4
    np.testing.assert_array_equal(segment_bounds(2, 10, "time", times=times), [0, 4, 10])
    dist = np.array([0, 0, 0, 0, 5, 10, 15, 20, 25, 30.0])  # stopped for the first 4 frames
    # Segment k holds the frames with distance in [k, k + 1) * 10 m.
    np.testing.assert_array_equal(segment_bounds(3, 10, "distance", distances=dist), [0, 5, 7, 10])
    with pytest.raises(SegmentationError, match="distance travelled"):
        segment_bounds(3, 10, "distance")
    with pytest.raises(SegmentationError, match="holds no frame"):
        segment_bounds(3, 4, "distance", distances=np.array([0, 0, 0, 30.0]))
    with pytest.raises(SegmentationError, match="at least as many frames"):
        segment_bounds(11, 10)


def test_ladder_overlaps_and_containment():
    assert ladder(300, 10, 2.0, 3) == [8, 15, 30]
    coarse, fine = segment_bounds(2, 12), segment_bounds(4, 12)
    np.testing.assert_array_equal(overlap_matrix(coarse, fine), [[1, 1, 0, 0], [0, 0, 1, 1]])
    np.testing.assert_array_equal(containing_segment(coarse, fine), [0, 0, 1, 1])
    np.testing.assert_array_equal(segment_of_frames(fine, 12), np.repeat(np.arange(4), 3))
    odd = segment_bounds(3, 12)  # [0, 4, 8, 12]: fine segment 1 (3..5) lies mostly in coarse segment 1
    np.testing.assert_array_equal(containing_segment(odd, fine), [0, 1, 1, 2])


# -- verification on hand-made score matrices ------------------------------------------------------------
def _P(n, hot, value=0.5):
    """A distribution matrix (n ref x n query) with query j's mass on reference hot[j]."""
    P = np.full((n, n), (1 - value) / (n - 1))
    for j, i in enumerate(hot):
        P[:, j] = (1 - value) / (n - 1)
        P[i, j] = value
    return P


def test_verification_accepts_only_what_all_scales_support():
    coarse, fine = segment_bounds(10, 200), segment_bounds(20, 200)
    # Coarse says query coarse segment j is at reference j; fine says j at j, except that fine segments
    # 4 and 5 point far away (reference 15), where the coarse scale does not agree.
    fine_hot = list(range(20))
    fine_hot[4] = fine_hot[5] = 15
    P = [_P(10, list(range(10))), _P(20, fine_hot)]
    result = verify(P, [coarse, fine], [coarse, fine])
    assert [h.answer for h in result[:4]] == [0, 1, 2, 3]
    assert result[4].answer is None and result[5].answer is None  # "no coherent match"
    assert not result[4].coherent and result[4].score == 0.0
    assert result[6].answer == 6
    assert result[6].score == pytest.approx(0.5 + 0.5)
    assert result[4].per_scale[1]["candidates"][0][0] == 15


def test_verification_k_candidates_and_ties():
    coarse, fine = segment_bounds(10, 100), segment_bounds(20, 100)
    Pc = np.full((10, 10), 0.1)
    Pf = np.full((20, 20), 0.05)
    # Two fine candidates tie (reference 4 and 6); both supported by coarse candidates 2 and 3 (K = 1 at the
    # coarse scale, so only coarse segment 2 counts: it holds fine 4 and 5).
    Pc[2, 0], Pc[3, 0] = 0.3, 0.2
    Pf[4, 0] = Pf[6, 0] = 0.2
    Pf[5, 0] = 0.1
    h = verify([Pc, Pf], [coarse, fine], [coarse, fine])[0]
    assert h.per_scale[0]["k"] == 1 and h.per_scale[1]["k"] == 2
    assert h.answer == 4  # 6 is not under coarse segment 2
    Pc[3, 0] = 0.3  # tie at the coarse scale: the lower index is the candidate
    assert verify([Pc, Pf], [coarse, fine], [coarse, fine])[0].answer == 4
    Pf[:, 0] = 0.05
    Pf[4, 0] = Pf[5, 0] = 0.2  # equal summed scores: the lower reference segment wins
    assert verify([Pc, Pf], [coarse, fine], [coarse, fine])[0].answer == 4


# -- SVMs -------------------------------------------------------------------------------------------------
def _toy(n=60, d=5, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = np.where(X[:, 0] + 0.5 * rng.normal(size=n) > 0.8, 1, -1)
    return X, y


@pytest.mark.parametrize("C, gamma", [(0.5, 0.01), (2.0, 0.1), (64.0, 0.5), (1024.0, 0.002)])
def test_smo_solves_what_libsvm_solves(C, gamma):
    # Solved tightly, both reach the same optimum; at libsvm's default tolerance, nearly the same one.
    # Compared on unseen points, where the decision values are not pinned to +-1 by the margin.
    X, y = _toy(n=120, seed=3)
    Xq = np.random.default_rng(9).normal(size=(400, X.shape[1]))
    K, Kq = np.exp(-gamma * squared_distances(X, X)), np.exp(-gamma * squared_distances(Xq, X))
    for tol, atol in ((1e-9, 1e-5), (1e-3, 2e-3)):
        svc = SVC(C=C, gamma=gamma, tol=tol).fit(X, y)
        support, dual, b = smo.fit(K, y.astype(float), C, tol)
        assert np.all(np.abs(dual) <= C * (1 + 1e-12)) and abs(dual.sum()) < 1e-9 * C * len(y)
        np.testing.assert_array_equal(support, np.sort(svc.support_))
        f, ref = Kq[:, support] @ dual + b, svc.decision_function(Xq)
        np.testing.assert_allclose(f, ref, atol=atol * max(1, C / 8))
        assert np.array_equal(f > 0, ref > 0)


def test_smo_stops_only_at_libsvm_optimality_on_the_whole_problem():
    # Shrinking sets variables aside; the answer must still satisfy libsvm's stopping rule over all of them.
    rng = np.random.default_rng(5)
    for n, C, gamma in [(300, 1024.0, 2.0 ** -9), (300, 8.0, 2.0 ** -3), (500, 256.0, 2.0 ** -12), (200, 0.5, 1.0)]:
        X = rng.normal(size=(n, 6))
        y = np.where(X[:, 0] + X[:, 1] ** 2 + 0.7 * rng.normal(size=n) > 1.2, 1.0, -1.0)
        K = np.exp(-gamma * squared_distances(X, X))
        support, dual, _ = smo.fit(K, y, C, 1e-3)
        alpha = np.zeros(n)
        alpha[support] = dual * y[support]
        assert np.all((alpha >= 0) & (alpha <= C)) and abs(alpha @ y) < 1e-9 * C * n
        v = y - K @ (alpha * y)  # -y * gradient
        up = np.where(y > 0, alpha < C, alpha > 0)
        down = np.where(y > 0, alpha > 0, alpha < C)
        assert v[up].max() - v[down].min() < 1e-3


def test_warm_started_c_sweep_matches_fits_from_scratch():
    X, y = _toy(n=150, seed=4)
    Cs = 2.0 ** np.arange(-1, 11)
    K = np.exp(-0.05 * squared_distances(X, X))
    for train, test in cv_folds(y, 5):
        swept = smo.c_sweep(K, y.astype(float), train, test, Cs, 1e-9)
        scratch = [np.mean(SVC(C=C, gamma=0.05, tol=1e-9).fit(X[train], y[train]).predict(X[test]) == y[test])
                   for C in Cs]
        np.testing.assert_array_equal(swept, scratch)


def test_grid_search_chooses_what_gridsearchcv_chooses():
    Cs, gammas = 2.0 ** np.arange(-1, 5), 2.0 ** np.arange(-9, 0, 2)
    for seed in range(3):
        X, y = _toy(seed=seed)
        C, gamma, acc, _ = grid_search(X, y, Cs, gammas, folds=5)
        ref = GridSearchCV(SVC(kernel="rbf"), {"C": Cs, "gamma": gammas}, cv=5).fit(X, y)
        assert (C, gamma) == (ref.best_params_["C"], ref.best_params_["gamma"])
        assert acc == pytest.approx(ref.best_score_)


def test_svm_array_scores_like_each_svm():
    X, _ = _toy(n=90)
    bounds = segment_bounds(9, 90)
    Cs, gammas = 2.0 ** np.arange(-1, 3), 2.0 ** np.arange(-5, 0, 2)
    svms = [train_segment_svm(X, bounds, i, 3, Cs, gammas, 3, 0, 9) for i in range(9)]
    array = SVMArray.stack(bounds, svms)
    Q = np.random.default_rng(5).normal(size=(7, 5))
    got = array.decision(Q)
    for i, s in enumerate(svms):
        want = np.exp(-s.gamma * squared_distances(Q, s.support_vectors)) @ s.dual + s.intercept
        np.testing.assert_allclose(got[:, i], want, atol=1e-9)


def test_npz_is_deterministic_and_never_pickles():
    arrays = {"a": np.arange(5), "b": np.ones((2, 3), np.float32)}
    assert npz_bytes(arrays) == npz_bytes(dict(reversed(list(arrays.items()))))
    back = read_npz(npz_bytes(arrays), 1 << 20)
    np.testing.assert_array_equal(back["b"], arrays["b"])
    import io
    buf = io.BytesIO()
    np.savez(buf, obj=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ValueError, match="unreadable"):
        read_npz(buf.getvalue(), 1 << 20)


# -- train and match end to end on the bundled real sample ------------------------------------------------
SCALES = "10,20,40"


@pytest.fixture
def trained(sample_trained):
    return sample_trained


def test_model_file_contents(trained, sample_summer):
    model_path, _ = trained
    with open_recording(model_path) as rec:
        names = {a.name: a.media_type for a in rec.attachments()}
        meta = rec.metadata()["mcaplace.model"]
        segs = [json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/segments"])]
    assert names == {"model.json": "application/json", "arrays.npz": "application/x-npz"}
    assert meta["scales"] == SCALES and meta["reference_name"] == "nordland-summer"
    assert len(segs) == 10 + 20 + 40
    schema = json_schema("mcaplace.Segment")
    for s in segs[:5]:
        jsonschema.validate(s, schema)
    model = read_model(model_path)
    assert model.scales == [10, 20, 40] and model.features.n_features == 38
    assert all(np.all(a.cv_accuracy > 0.5) for a in model.arrays)


def test_matches_file_contents(trained, sample_winter):
    _, matches = trained
    with open_recording(matches) as rec:
        chans = {c.topic: (c.schema_name, c.message_count) for c in rec.channels()}
        msgs = [json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/match"])]
        times = rec.message_times("/mcaplace/match")
    with open_recording(sample_winter) as q:
        assert np.array_equal(times, q.message_times("/camera/image/compressed"))
    assert chans["/mcaplace/match"] == ("mcaplace.PlaceMatch", 300)
    assert chans["/mcaplace/match/image"] == ("foxglove.CompressedImage", 300)
    assert chans["/mcaplace/match/annotations"] == ("foxglove.ImageAnnotations", 300)
    assert chans["/mcaplace/log"][0] == "foxglove.Log"
    assert chans["/camera/image/compressed"] == ("foxglove.CompressedImage", 300)  # query copied
    schema = json_schema("mcaplace.PlaceMatch")
    for m in msgs[::37]:
        jsonschema.validate(m, schema)
    assert [m["frame_index"] for m in msgs] == list(range(300))
    assert all(len(m["scales"]) == 3 for m in msgs)
    coherent = [m for m in msgs if m["coherent"]]
    assert coherent and all(m["answer"] >= 0 and m["answer_first_frame"] <= m["place_frame"] <= m["answer_last_frame"]
                            for m in coherent)
    assert all(m["answer"] == -1 and m["place_frame"] == -1 for m in msgs if not m["coherent"])
    assert all("place_latitude" in m for m in coherent)  # the sample's reference has GPS


def test_model_reloads_and_scores_identically_in_a_new_process(trained, sample_winter):
    model_path, _ = trained
    code = ("import sys, numpy as np; from mcaplace.outputs.modelfile import read_model;"
            "from mcaplace.traverse import load_traverse; from mcaplace.recognition.matching import match_traverse;"
            "m = read_model(sys.argv[1]); t = load_traverse(sys.argv[2], m.conf);"
            "r = match_traverse(m, t.descriptors, t.times, t.distances);"
            "sys.stdout.write(np.concatenate([p.ravel() for p in r.P]).tobytes().hex())")
    out = subprocess.run([sys.executable, "-c", code, str(model_path), str(sample_winter)], capture_output=True,
                         text=True, check=True).stdout
    from mcaplace.recognition.matching import match_traverse
    from mcaplace.traverse import load_traverse
    m = read_model(model_path)
    t = load_traverse(sample_winter, m.conf)
    here = np.concatenate([p.ravel() for p in match_traverse(m, t.descriptors, t.times, t.distances).P])
    assert here.tobytes().hex() == out


@pytest.mark.parametrize("config", ["paper", "default"])
def test_same_seed_gives_identical_outputs(tmp_path, trained, sample_default, sample_summer, sample_winter, run_cli,
                                           config):
    model_path, matches = trained if config == "paper" else sample_default
    again = tmp_path / "again.mcap"
    args = ["--config", "paper", "--scales", SCALES, "--grid", "coarse"] if config == "paper" else []
    assert run_cli("train", sample_summer, "-o", again, *args, "-q", "--jobs", "2", "--threads", "2").code == 0
    with open_recording(model_path) as a, open_recording(again) as b:
        assert [x.data for x in a.attachments()] == [x.data for x in b.attachments()]
    m2 = tmp_path / "m2.mcap"
    assert run_cli("match", again, sample_winter, "-o", m2, "-q").code == 0
    with open_recording(matches) as a, open_recording(m2) as b:
        assert [m.data for _, _, m in a.iter_messages(["/mcaplace/match"])] == \
               [m.data for _, _, m in b.iter_messages(["/mcaplace/match"])]


@pytest.mark.slow  # compiles the filter's kernels into a new cache, about 30 s: run by .ci/run
@pytest.mark.timeout(600)
def test_a_first_run_matches_as_the_next(tmp_path, sample_default, sample_winter):
    """The first run on a machine compiles the kernels, the next loads them from numba's cache: both give
    the same bytes (with fastmath, the hypothesis filter's confidences differed in their last bit)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    outs = []
    for run in ("first", "next"):
        outs.append(tmp_path / f"{run}.mcap")
        r = subprocess.run([sys.executable, "-m", "mcaplace", "match", str(sample_default[0]), str(sample_winter),
                            "-o", str(outs[-1]), "-q"], env=env, capture_output=True, text=True, timeout=540)
        assert r.returncode == 0, r.stderr
    with open_recording(outs[0]) as a, open_recording(outs[1]) as b:
        assert [x.data for x in a.attachments()] == [x.data for x in b.attachments()]
        assert [m.data for _, _, m in a.iter_messages()] == [m.data for _, _, m in b.iter_messages()]


def test_train_and_match_bad_input(tmp_path, run_cli, sample_summer, sample_winter, trained):
    model_path, _ = trained
    out = tmp_path / "m.mcap"
    assert_bad_input(run_cli("train", sample_summer, "-o", out, "--scales", "1,10"), "scale 1", "other segment")
    assert_bad_input(run_cli("train", sample_summer, "-o", out, "--config", "paper", "--scales", "10,200"),
                     "scale 200", "at least 2")
    # A recording without odometry or GPS cannot be segmented by distance.
    from mcaplace.cli import main
    plain = tmp_path / "plain.mcap"
    assert main(["convert", str(sample_summer), "-o", str(plain), "-q"]) == 0
    with open_recording(plain) as rec:
        assert "/mcaplace/odometer" in rec.topics()  # copied through: still has distance
    nogps = tmp_path / "nogps.mcap"
    from conftest import SAMPLE
    assert main(["convert", str(SAMPLE / "summer"), "-o", str(nogps), "-q"]) == 0
    assert_bad_input(run_cli("train", nogps, "-o", out, "--segment-by", "distance"), "nogps.mcap",
                     "distance travelled")
    # A query shorter than one segment per finest scale.
    short = tmp_path / "short.mcap"
    assert main(["convert", str(SAMPLE / "winter"), "-o", str(short), "--max-frames", "30", "-q"]) == 0
    assert_bad_input(run_cli("match", model_path, short, "-o", out), "short.mcap", "cannot segment")
    # Not a model; a model of an unknown format version.
    assert_bad_input(run_cli("match", sample_summer, sample_winter, "-o", out), "summer.mcap", "not an mcaplace model")
    assert_bad_input(run_cli("match", model_path, sample_winter, "-o", out, "--reference", sample_winter),
                     "winter.mcap", "not the recording")
    assert not out.exists()


def test_tampered_models_are_refused(tmp_path, trained, run_cli, sample_winter):
    from mcaplace.io.writer import RecordingWriter, dumps
    model_path, _ = trained
    with open_recording(model_path) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    desc, arrays = json.loads(att["model.json"]), read_npz(att["arrays.npz"], 1 << 30)

    def write(name, d, a):
        p = tmp_path / name
        with RecordingWriter(p) as w:
            w.attach("model.json", "application/json", dumps(d))
            w.attach("arrays.npz", "application/x-npz", npz_bytes(a))
        return p

    cases = {
        "version": ({**desc, "format_version": 99}, arrays, "format version 99"),
        "shape": (desc, {**arrays, "scale0_dual": arrays["scale0_dual"][:-1]}, "scale0_dual"),
        "nan": (desc, {**arrays, "scale_width": np.full_like(arrays["scale_width"], np.nan)}, "NaN"),
        "extra": (desc, {**arrays, "evil": np.zeros(3)}, "do not match"),
        "dtype": (desc, {**arrays, "scale1_gamma": arrays["scale1_gamma"].astype(np.float32)}, "scale1_gamma"),
        "rule": ({**desc, "params": {**desc["params"], "decide": "vote"}}, arrays, "decide must be"),
        "grid": ({**desc, "params": {**desc["params"], "grid": "all"}}, arrays, "svm.grid 'all'"),
    }
    for name, (d, a, words) in cases.items():
        p = write(f"{name}.mcap", d, a)
        assert_bad_input(run_cli("match", p, sample_winter, "-o", tmp_path / "o.mcap"), f"{name}.mcap", words)


def test_a_model_stores_each_reference_feature_once_and_reads_format_2(tmp_path, trained, run_cli, sample_winter):
    from mcaplace.io.writer import RecordingWriter, dumps
    model_path, _ = trained
    with open_recording(model_path) as rec:
        att = {a.name: a.data for a in rec.attachments()}
    desc, arrays = json.loads(att["model.json"]), read_npz(att["arrays.npz"], 1 << 30)
    assert desc["format_version"] == 4 and not any(k.endswith("support_vectors") for k in arrays)
    model = read_model(model_path)
    for a in model.arrays:  # rebuilt from the reference features of the support frames
        assert np.array_equal(a.support_vectors, model.reference_features[a.support_frames])
    # A model of mcaplace 0.3-0.4 (format 2, support vectors stored) still matches the same.
    old = dict(arrays)
    for s, a in enumerate(model.arrays):
        old[f"scale{s}_support_vectors"] = a.support_vectors
    old_desc = {**desc, "format_version": 2,
                "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in sorted(old.items())}}
    v2 = tmp_path / "v2.mcap"
    with RecordingWriter(v2) as w:
        w.attach("model.json", "application/json", dumps(old_desc))
        w.attach("arrays.npz", "application/x-npz", npz_bytes(old))
    for p in (model_path, v2):
        assert run_cli("match", p, sample_winter, "-o", tmp_path / f"{p.stem}-m.mcap", "-q").code == 0
    places = []
    for p in (model_path, v2):
        with open_recording(tmp_path / f"{p.stem}-m.mcap") as rec:
            places.append([json.loads(m.data)["place_frame"] for _, _, m in rec.iter_messages(["/mcaplace/match"])])
    assert places[0] == places[1]


# -- the default recogniser --------------------------------------------------------------------------------
def test_recogniser_configurations_are_typed_checked_and_round_trip():
    import dataclasses
    from mcaplace.recognition.training import settings
    from mcaplace.confs import RECOGNISERS
    from mcaplace.options import TrainOptions
    from mcaplace.recognisers import ConfError, FilterConf, Fusion, SVMConf, Verification, from_params, to_params

    assert isinstance(RECOGNISERS["paper"], Verification) and isinstance(RECOGNISERS["default"], Fusion)
    for conf in RECOGNISERS.values():
        assert from_params(json.loads(json.dumps(to_params(conf)))) == conf
        with pytest.raises(dataclasses.FrozenInstanceError):
            conf.query_cut = "count"
    for bad, words in [(lambda: SVMConf(grid="all"), "svm.grid"), (lambda: SVMConf(negatives=0), "negatives"),
                       (lambda: FilterConf(leave=2.0), "between 0 and 1"), (lambda: FilterConf(motion="gps"), "motion")]:
        with pytest.raises(ConfError, match=words):
            bad()
    # Options override the named configuration, and only the parts that they name.
    lines = settings(TrainOptions(cache=False, decision="lines", sequence_length=30, negatives=5))
    assert (lines.decide, lines.sequence.length, lines.svm.negatives) == ("sequence", 30, 5)
    assert lines.filter == RECOGNISERS["default"].filter and lines.svm.exclusion == 10
    paper = settings(TrainOptions(cache=False, config="paper", scales=(40, 10), grid="fixed", include_neighbours=True))
    assert paper.scales.counts == (10, 40) and paper.svm.grid == "fixed" and paper.svm.exclusion == 0


def test_the_configuration_is_recorded_and_followed(sample_default, trained):
    from mcaplace.confs import RECOGNISERS

    model = read_model(sample_default[0])
    assert model.params["config"] == "default" and model.params["decide"] == "hypotheses"
    assert model.recogniser == RECOGNISERS["default"]  # recorded flat, read back typed
    assert model.params["grid"] == "fixed" and set(np.concatenate([a.gamma for a in model.arrays])) == {2.0 ** -5}
    assert [a.n_segments for a in model.arrays] == [300]  # one exemplar SVM per frame
    with open_recording(sample_default[0]) as rec:
        assert json.loads(rec.metadata()["mcaplace.model"]["params"])["config"] == "default"
    assert read_model(trained[0]).params["config"] == "paper"


@pytest.mark.parametrize("sizes", ["1", "2", "4", "1,2,4"])
def test_a_self_match_finds_every_frame_at_every_scale(tmp_path, run_cli, sample_summer, sizes):
    model, out = tmp_path / "m.mcap", tmp_path / "x.mcap"
    assert run_cli("train", sample_summer, "-o", model, "--segment-sizes", sizes, "-q").code == 0
    assert run_cli("match", model, sample_summer, "-o", out, "-q").code == 0
    with open_recording(out) as rec:
        place = np.array([json.loads(m.data)["place_frame"] for _, _, m in rec.iter_messages(["/mcaplace/match"])])
    assert np.mean(place == np.arange(300)) >= 0.99, sizes


@pytest.mark.slow  # over 4 s: run by .ci/run (python -m pytest -m slow)
def test_a_clip_at_another_speed_is_cut_by_the_reference_segment_size(tmp_path, run_cli, sample_summer):
    from mcaplace.recognition.matching import query_bounds

    # The middle third of the winter traverse at every second frame, as a recording of its own.
    clip_dir = tmp_path / "clip"
    clip_dir.mkdir()
    names = sorted((SAMPLE / "winter").glob("*.png"))[100:200:2]
    for p in names:
        (clip_dir / p.name).write_bytes(p.read_bytes())
    gps = tmp_path / "gps.csv"
    rows = (SAMPLE / "gps.csv").read_text().splitlines()
    header, body = rows[0], rows[1:]
    keyed = {int(r.split(",")[0]): r.split(",", 1)[1] for r in body}
    gps.write_text(header + "\n" + "".join(f"{i},{keyed[100 + 2 * i]}\n" for i in range(len(names)) if 100 + 2 * i in keyed))
    clip = tmp_path / "clip.mcap"
    assert run_cli("convert", clip_dir, "-o", clip, "--fps", "1", "--gps", gps, "-q").code == 0
    table = tmp_path / "truth.csv"
    table.write_text("query,reference\n" + "".join(f"{i},{100 + 2 * i}\n" for i in range(len(names))))
    for config in ("default", "paper"):
        model = tmp_path / f"{config}.mcap"
        args = ["--config", "paper", "--scales", "10,20,40", "--grid", "coarse"] if config == "paper" else []
        assert run_cli("train", sample_summer, "-o", model, "--segment-by", "distance", *args, "-q").code == 0
        m = read_model(model)
        from mcaplace.traverse import open_traverse
        info = open_traverse(clip)
        bounds = query_bounds(m, len(info.times), info.times, info.distances)
        counts = [len(b) - 1 for b in bounds]
        if config == "default":  # a third of the route's distance: about a third of the reference's segments
            want = [min(len(names), S / 3) for S in m.scales]  # (a segment needs a frame)
            assert all(abs(c - w) <= 0.15 * w + 1 for c, w in zip(counts, want)), (counts, m.scales)
        else:  # the paper cuts every query into as many segments as the reference
            assert counts == m.scales
        out = tmp_path / f"{config}-x.mcap"
        assert run_cli("match", model, clip, "-o", out, "-q").code == 0
        for truth in (["--ground-truth", table, "--tolerance", "2"], ["--ground-truth", "position", "--metres", "300"]):
            r = run_cli("evaluate", out, "-o", tmp_path / f"{config}-{truth[1].__class__.__name__}-{len(truth)}", *truth, "-q")
            assert r.code == 0, r.err


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
def test_a_thread_setting_blas_limits_does_not_change_another_threads_results():
    """A live server's thread and a training in one process both limit BLAS to one thread: the training's
    PCA must be the same bits whatever the other thread does meanwhile (threadpoolctl is not thread-safe)."""
    import threading
    import time

    from mcaplace.determinism import blas_one_thread
    from mcaplace.features import FeatureModel, get_conf

    D = np.random.default_rng(0).standard_normal((800, 3072)).astype(np.float32)
    alone = FeatureModel(get_conf("pca"), 0).fit(D).pca.components_
    stop = threading.Event()

    def other():
        while not stop.is_set():
            with blas_one_thread():
                time.sleep(0.002)

    thread = threading.Thread(target=other)
    thread.start()
    try:
        fits = [FeatureModel(get_conf("pca"), 0).fit(D).pca.components_ for _ in range(12)]
    finally:
        stop.set()
        thread.join()
    assert all(np.array_equal(f, alone) for f in fits)
