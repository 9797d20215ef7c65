"""nbrdf: sources against the formula of shared/data/README.md, evaluated here bin by bin."""

import math

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.io.nbrdf import nbrdf_names, nbrdf_weights_path, read_nbrdf

SHAPES = {"W1": (6, 21), "b1": (21,), "W2": (21, 21), "b2": (21,), "W3": (21, 3), "b3": (3,)}


def network(w, theta_h, theta_d, phi_d):
    """The README formula, literally, for one bin (float64)."""
    x = np.array(
        [
            math.sin(theta_h),
            0.0,
            math.cos(theta_h),
            math.sin(theta_d) * math.cos(phi_d),
            math.sin(theta_d) * math.sin(phi_d),
            math.cos(theta_d),
        ]
    )
    f = {k: np.asarray(v, dtype=np.float64) for k, v in w.items()}
    y = np.maximum(x @ f["W1"] + f["b1"], 0.0)
    y = np.maximum(y @ f["W2"] + f["b2"], 0.0)
    return np.exp(y @ f["W3"] + f["b3"]) - 1.0


def centre(i, j, k):
    return (
        (math.pi / 2) * ((i + 0.5) / 90) ** 2,
        (j + 0.5) * math.pi / 180,
        (k + 0.5) * math.pi / 180,
    )


def horizon_ok():
    off = 0.5
    th = (math.pi / 2) * ((np.arange(90) + off) / 90) ** 2
    td = (np.arange(90) + off) * (math.pi / 2) / 90
    pd = (np.arange(180) + off) * math.pi / 180
    a = np.cos(th)[:, None, None] * np.cos(td)[None, :, None]
    b = np.sin(th)[:, None, None] * np.sin(td)[None, :, None] * np.cos(pd)[None, None, :]
    return (a - b > 0) & (a + b > 0)


def fake_weights(rng, positive=True):
    w = {k: rng.normal(0.0, 0.5, s).astype(np.float32) for k, s in SHAPES.items()}
    if positive:  # small last layer, b3 = 1: output near e - 1 > 0 everywhere
        w["W3"] = (0.01 * w["W3"]).astype(np.float32)
        w["b3"] = np.ones(3, np.float32)
    return w


@pytest.fixture(scope="module")
def fake_npz(tmp_path_factory):
    rng = np.random.default_rng(5)
    mats = {"gold-paint": fake_weights(rng), "gold-paint-2": fake_weights(rng)}
    mats["dark-thing"] = fake_weights(rng, positive=False)
    mats["dark-thing"]["b3"] = np.array([-0.05, 0.5, 0.5], np.float32)  # slightly negative R
    arrays = {f"{m}/{k}": v for m, w in mats.items() for k, v in w.items()}
    arrays["incomplete/W1"] = np.zeros((6, 21), np.float32)
    path = tmp_path_factory.mktemp("weights") / "fake_nbrdf.npz"
    np.savez(path, **arrays)
    return path, mats


@pytest.fixture(scope="module")
def gold(fake_npz):
    return read_nbrdf("gold-paint", weights=fake_npz[0])


def test_names(fake_npz):
    assert nbrdf_names(fake_npz[0]) == ["dark-thing", "gold-paint", "gold-paint-2"]


def test_values_against_formula_at_bins(fake_npz, gold):
    path, mats = fake_npz
    for i, j, k in ((0, 0, 0), (3, 17, 5), (45, 30, 170), (89, 0, 90), (20, 60, 33)):
        expect = network(mats["gold-paint"], *centre(i, j, k))
        np.testing.assert_allclose(gold.values[i, j, k], expect, rtol=1e-12)
        assert gold.mask[i, j, k].all()
    assert gold.provenance == {
        "kind": "nbrdf",
        "name": "gold-paint",
        "weights": str(path.resolve()),
        "n_negative": 0,
        "n_nonfinite": 0,
    }


def test_masked_exactly_below_the_horizon(gold):
    ok = horizon_ok()
    for c in range(3):
        np.testing.assert_array_equal(gold.mask[..., c], ok)
    assert np.all(gold.values[~gold.mask] == 0.0)
    assert np.all(gold.values[gold.mask] > 0.0)


def test_negative_outputs_are_masked_and_counted(fake_npz):
    path, mats = fake_npz
    t = read_nbrdf("dark-thing", weights=path)
    ok = horizon_ok()
    # independent count of negative red outputs above the horizon on a strided subgrid
    for i, j, k in ((10, 10, 10), (40, 5, 100), (2, 70, 3)):
        v = network(mats["dark-thing"], *centre(i, j, k))
        assert t.mask[i, j, k, 0] == (bool(ok[i, j, k]) and v[0] >= 0)
    assert t.provenance["n_negative"] == int((ok[..., None] & ~t.mask).sum())
    assert t.provenance["n_negative"] > 0
    assert np.all(t.values >= 0.0)


def test_lower_convention_evaluates_at_lower_edges(fake_npz):
    path, mats = fake_npz
    t = read_nbrdf("gold-paint", weights=path, convention="lower")
    i, j, k = 30, 20, 10
    expect = network(
        mats["gold-paint"], (math.pi / 2) * (i / 90) ** 2, math.radians(j), math.radians(k)
    )
    np.testing.assert_allclose(t.values[i, j, k], expect, rtol=1e-12)
    assert t.convention == "lower"


def test_unknown_name_lists_close_matches(fake_npz):
    path, _ = fake_npz
    with pytest.raises(BadInput) as e:
        read_nbrdf("gold-pant", weights=path)
    msg = str(e.value)
    assert "gold-paint" in msg and str(path) in msg and "close matches" in msg
    with pytest.raises(BadInput, match="3 materials"):
        read_nbrdf("zzzzzz", weights=path)
    with pytest.raises(BadInput):  # an incomplete entry is not a material
        read_nbrdf("incomplete", weights=path)


def test_weights_path_resolution(tmp_path, monkeypatch, fake_npz):
    monkeypatch.delenv("BAYESBRDF_DATA", raising=False)
    monkeypatch.setattr("bayesbrdf.core.data.default_data_home", lambda: None)  # no checkout
    with pytest.raises(BadInput) as e:
        nbrdf_weights_path()
    assert "BAYESBRDF_DATA" in str(e.value) and "nbrdf_weights" in str(e.value)
    monkeypatch.setenv("BAYESBRDF_DATA", str(tmp_path))
    with pytest.raises(BadInput) as e:
        nbrdf_weights_path()
    assert str(tmp_path / "nbrdf" / "merl_nbrdf.npz") in str(e.value)
    (tmp_path / "nbrdf").mkdir()
    target = tmp_path / "nbrdf" / "merl_nbrdf.npz"
    target.write_bytes(fake_npz[0].read_bytes())
    assert nbrdf_weights_path() == target
    # explicit wins over the environment
    assert nbrdf_weights_path(fake_npz[0]) == fake_npz[0]
    with pytest.raises(BadInput, match="does not exist"):
        nbrdf_weights_path(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(BadInput, match="not a readable"):
        nbrdf_names(bad)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(BadInput, match="a single array, not an .npz"):
        nbrdf_names(single)


@pytest.mark.data
def test_brass_against_formula(data_dir):
    path = data_dir / "nbrdf" / "merl_nbrdf.npz"
    z = np.load(path)
    w = {k: z[f"brass/{k}"] for k in SHAPES}
    t = read_nbrdf("brass", weights=path)
    for i, j, k in ((0, 29, 0), (0, 30, 90), (40, 40, 40), (10, 70, 150)):
        np.testing.assert_allclose(t.values[i, j, k], network(w, *centre(i, j, k)), rtol=1e-10)
    # README: about 224 at θh = 0, θd = 30°; the bins beside that point are close to it
    assert 150 < network(w, 0.0, math.radians(30), 0.0)[0] < 300
    assert 150 < t.values[0, 29, 0, 0] < 300
    # DESIGN §1.3: brass gives ~0.018 at θh = 60°, θd = 85°, φd = 170°, below the horizon;
    # that point's bin (73, 85, 170) is masked
    v = network(w, math.radians(60), math.radians(85), math.radians(170))
    assert np.all(np.isfinite(v)) and np.all(np.abs(v - 0.018) < 0.005)
    assert not t.mask[73, 85, 170].any() and np.all(t.values[73, 85, 170] == 0)
    # masked exactly below the horizon (and where the fit goes negative, counted)
    ok = horizon_ok()
    assert not (t.mask & ~ok[..., None]).any()
    assert int((ok[..., None] & ~t.mask).sum()) == t.provenance["n_negative"]
    assert t.provenance["n_nonfinite"] == 0
