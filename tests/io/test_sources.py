"""Source strings -> readers (DESIGN §1.3)."""

import argparse
import sys
import types

import numpy as np
import pytest

from bayesbrdf.cli.args import add_source_argument, open_source_from_args
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.io.sources import open_source


@pytest.fixture(scope="module")
def merl_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("merl") / "m.binary"
    path.write_bytes(np.array([90, 90, 180], "<i4").tobytes() + np.full(3 * 1458000, 3.0).tobytes())
    return path


@pytest.fixture(scope="module")
def tiny_npz(tmp_path_factory):
    rng = np.random.default_rng(0)
    shapes = {"W1": (6, 21), "b1": (21,), "W2": (21, 21), "b2": (21,), "W3": (21, 3), "b3": (3,)}
    arrays = {f"mat/{k}": rng.normal(0, 0.1, s).astype(np.float32) for k, s in shapes.items()}
    path = tmp_path_factory.mktemp("w") / "w.npz"
    np.savez(path, **arrays)
    return path


def test_path_source(merl_file):
    t = open_source(str(merl_file), convention="lower")
    assert t.provenance["kind"] == "merl" and t.provenance["source"] == str(merl_file)
    assert t.convention == "lower"
    assert t.values[0, 0, 0, 1] == 3.0 * (1.15 / 1500.0)


def test_nbrdf_source(tiny_npz):
    t = open_source("nbrdf:mat", nbrdf_weights=tiny_npz)
    assert t.provenance["kind"] == "nbrdf" and t.provenance["name"] == "mat"
    assert t.provenance["source"] == "nbrdf:mat"


def test_empty_specs():
    for spec in ("", "nbrdf:", "synthetic:"):
        with pytest.raises(BadInput):
            open_source(spec)


def test_synthetic_calls_synthetic_table(monkeypatch):
    calls = []

    def synthetic_table(preset, *, noise=None, seed=None, convention="centre"):
        calls.append((preset, noise, seed, convention))
        z = np.zeros((90, 90, 180, 3))
        return BRDFTable(
            values=z, mask=z > 0, convention=convention, provenance={"kind": "synthetic"}
        )

    fake = types.ModuleType("bayesbrdf.io.synthetic")
    fake.synthetic_table = synthetic_table
    monkeypatch.setitem(sys.modules, "bayesbrdf.io.synthetic", fake)
    t = open_source("synthetic:gold", synthetic_noise=0.1, synthetic_seed=3, convention="lower")
    assert calls == [("gold", 0.1, 3, "lower")]
    assert t.provenance == {"kind": "synthetic", "source": "synthetic:gold"}


def test_args_helpers(merl_file, tiny_npz):
    parser = argparse.ArgumentParser()
    add_source_argument(parser, nargs="+")
    ns = parser.parse_args([str(merl_file), "nbrdf:mat"])
    assert ns.source == [str(merl_file), "nbrdf:mat"]
    ns.nbrdf_weights, ns.convention, ns.allow_nonfinite = str(tiny_npz), "lower", False
    ns.synthetic_noise = ns.synthetic_seed = None
    t = open_source_from_args("nbrdf:mat", ns)
    assert t.convention == "lower" and t.provenance["weights"] == str(tiny_npz.resolve())
    # options absent from the namespace take their defaults
    assert open_source_from_args(str(merl_file), argparse.Namespace()).convention == "centre"
