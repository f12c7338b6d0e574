"""Features: exact LMgist, preprocessing, PCA and the per-recording cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import DATA
from mcaplace.features import FeatureModel, PCA, Preprocess, describe, get_conf, gist
from mcaplace.traverse import load_traverse
from plain import straightforward_gist

GIST = DATA / "gist"


def _reference():
    names = (GIST / "files.txt").read_text().split()
    return np.stack([cv2.imread(str(GIST / n), cv2.IMREAD_GRAYSCALE) for n in names]), np.load(GIST / "lmgist.npy")


def test_gist_matches_lmgist_reference():
    images, ref = _reference()
    got = gist(images)
    assert got.shape == (12, 512) and got.dtype == np.float32
    assert np.abs(got - ref).max() < 1e-5
    assert np.abs(gist(images.astype(np.float64)) - ref).max() < 1e-5  # float input too
    assert np.abs(straightforward_gist(images[3]) - ref[3]).max() < 1e-5


def test_gist_is_deterministic_and_batch_independent():
    images, _ = _reference()
    a = gist(images)
    b = np.concatenate([gist(images[i:i + 1]) for i in range(len(images))])
    np.testing.assert_array_equal(a, gist(images))
    np.testing.assert_allclose(a, b, atol=1e-7)


@pytest.mark.parametrize("value", [0, 128, 255])
def test_black_and_constant_frames_give_finite_features(value):
    frame = np.full((32, 64), value, np.uint8)
    g = gist(frame[None].repeat(2, axis=0))
    assert np.all(np.isfinite(g)) and np.all(g == 0)  # defined: a constant image has no texture energy
    for name in ("pca", "gist"):
        conf = get_conf(name)
        rng = np.random.default_rng(1)
        ref = describe([rng.integers(0, 255, (32, 64), dtype=np.uint8) for _ in range(50)], conf)
        model = FeatureModel(conf).fit(ref)
        z = model.transform(describe([frame], conf))
        assert np.all(np.isfinite(z))


def test_preprocess_equalises_at_full_resolution_then_resizes():
    pre = Preprocess()
    img = np.tile(np.linspace(100, 140, 64).astype(np.uint8), (32, 1))
    out = pre(img)
    assert out.shape == (48, 64) and out.dtype == np.uint8
    assert out.max() - out.min() > 200  # equalised: the narrow range is stretched
    colour = cv2.merge([img, img, img])
    np.testing.assert_array_equal(pre(colour), out)
    big = cv2.resize(img, (640, 320), interpolation=cv2.INTER_NEAREST)
    assert pre(big).shape == (48, 64)  # wrong-sized input is resized as configured
    assert Preprocess(equalize=False)(img).max() <= 140


def test_pca_randomized_gives_the_exact_subspace():
    images = [cv2.imread(str(DATA / "nordland" / "summer" / f"{i:04d}.png"), 0) for i in range(0, 300, 2)]
    X = describe(images, get_conf("pca"))
    fast = PCA(38, seed=0).fit(X)
    Xc = X - X.mean(axis=0)
    _, S, Vt = np.linalg.svd(Xc, full_matrices=False)
    # Principal angles between the subspaces: cosines all close to 1 for the leading components.
    cos = np.linalg.svd(fast.components_[:20] @ Vt[:20].T, compute_uv=False)
    assert cos.min() > 0.999
    np.testing.assert_allclose(fast.explained_variance_[:10], S[:10] ** 2 / (len(X) - 1), rtol=1e-3)
    frac = PCA(0.90).fit(X)
    k = frac.components_.shape[0]
    ratio = np.cumsum(S**2) / np.sum(S**2)
    assert ratio[k - 1] >= 0.90 and (k == 1 or ratio[k - 2] < 0.90)
    np.testing.assert_array_equal(PCA(38, seed=0).fit(X).components_, fast.components_)  # deterministic


def test_feature_model_is_fitted_on_reference_and_applied_unchanged():
    conf = get_conf("gist")
    rng = np.random.default_rng(0)
    ref = describe([rng.integers(0, 255, (32, 64), dtype=np.uint8) for _ in range(80)], conf)
    query = describe([rng.integers(0, 255, (32, 64), dtype=np.uint8) for _ in range(10)], conf)
    model = FeatureModel(conf).fit(ref)
    z = model.transform(ref)
    assert z.shape == (80, 32) and z.dtype == np.float32
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-4)
    np.testing.assert_allclose(z.std(axis=0), 1, atol=1e-3)
    before = model.transform(query)
    again = FeatureModel.from_arrays(conf, model.to_arrays())
    np.testing.assert_array_equal(again.transform(query), before)
    # Fitting on the query would change the answer: the reference's statistics are what is used.
    assert not np.allclose(FeatureModel(conf).fit(np.concatenate([ref, query])).transform(query), before)


def test_feature_cache_is_reused_and_invalidated(tmp_path, sample_summer, monkeypatch):
    import shutil

    rec = tmp_path / "r.mcap"
    shutil.copy(sample_summer, rec)
    conf = get_conf("pca")
    first = load_traverse(rec, conf)
    caches = list(tmp_path.glob("r.mcap.*.features.arrow"))
    assert len(caches) == 1
    assert first.descriptors.shape == (300, 64 * 48) and len(first.times) == 300
    assert first.distances is not None and first.distances[0] == 0
    calls = []
    import mcaplace.traverse.cache as fs
    monkeypatch.setattr(fs, "describe", lambda imgs, c: calls.append(1) or describe(imgs, c))
    second = load_traverse(rec, conf)
    assert not calls  # served from the cache
    np.testing.assert_array_equal(second.descriptors, first.descriptors)
    load_traverse(rec, get_conf("gist"))  # another descriptor: another cache file
    assert len(list(tmp_path.glob("r.mcap.*.features.arrow"))) == 2
    calls.clear()
    rec.write_bytes(sample_summer.read_bytes()[:-1] + b"\x00")  # any change of content invalidates
    load_traverse(rec, conf)
    assert calls
