"""Batch sources, task names and seeds (no fitting)."""

import json
import os

import numpy as np
import pytest

from bayesbrdf.batch.sources import expand_sources, source_key
from bayesbrdf.batch.tasks import SourceOptions, make_tasks, safe_name, task_seed
from bayesbrdf.core.errors import BadInput
from bayesbrdf.fitting import FitOptions
from bayesbrdf.io.synthetic import PRESETS
from bayesbrdf.physics.model import ModelSpec


def test_synthetic_all_and_patterns():
    assert expand_sources(["synthetic:all"]) == [f"synthetic:{p}" for p in PRESETS]
    metals = expand_sources(["synthetic:metal-*"])
    assert metals == [f"synthetic:{p}" for p in PRESETS if p.startswith("metal-")]
    assert len(metals) == 2


def test_duplicates_dropped_in_order(tmp_path):
    f = tmp_path / "a.binary"
    f.write_bytes(b"x")
    rel = os.path.relpath(f)
    out = expand_sources(["synthetic:plastic", str(f), rel, "synthetic:plastic"])
    assert out == ["synthetic:plastic", str(f)]


def test_list_file_globs_and_folders(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for name in ("b.binary", "a.binary", "notes.txt"):
        (data / name).write_bytes(b"x")
    lst = tmp_path / "list.txt"
    lst.write_text("# materials\n\ndata/a.binary   # relative to the list\nsynthetic:sharp\n")
    assert expand_sources([f"@{lst}"]) == [str(data / "a.binary"), "synthetic:sharp"]
    assert expand_sources([str(data / "*.binary")]) == [
        str(data / "a.binary"),
        str(data / "b.binary"),
    ]
    assert expand_sources([str(data)]) == [str(data / "a.binary"), str(data / "b.binary")]


@pytest.mark.parametrize(
    "spec, message",
    [
        ("synthetic:nope", "unknown preset"),
        ("synthetic:zz*", "no preset matches"),
        ("synthetic:", "no name after"),
        ("/no/such/file.binary", "no such file"),
        ("/no/such/*.binary", "no file matches"),
        ("@/no/such/list.txt", "cannot read the source list"),
        ("", "empty source"),
    ],
)
def test_bad_sources(spec, message):
    with pytest.raises(BadInput, match=message):
        expand_sources([spec])


def test_empty_list_file(tmp_path):
    lst = tmp_path / "empty.txt"
    lst.write_text("# nothing\n\n")
    with pytest.raises(BadInput, match="names no source"):
        expand_sources([f"@{lst}"])


def test_nbrdf_all(data_dir):
    weights = data_dir / "nbrdf" / "merl_nbrdf.npz"
    every = expand_sources(["nbrdf:all"], nbrdf_weights=weights)
    assert len(every) == 100 and "nbrdf:brass" in every
    assert expand_sources(["nbrdf:*-fabric"], nbrdf_weights=weights) == [
        s for s in every if s.endswith("-fabric")
    ]
    with pytest.raises(BadInput, match="close matches: brass"):
        expand_sources(["nbrdf:bras"], nbrdf_weights=weights)


def test_safe_names_are_distinct_per_folder(tmp_path):
    a, b = tmp_path / "x" / "m.binary", tmp_path / "y" / "m.binary"
    assert safe_name(str(a), "lambert+ggx") != safe_name(str(b), "lambert+ggx")
    assert safe_name("nbrdf:brass", "lambert+ggx") == "nbrdf-brass__lambert+ggx"
    assert safe_name("synthetic:sharp", "lambert+ggx+auto") == "synthetic-sharp__lambert+ggx+auto"
    assert "/" not in safe_name("nbrdf:a/b c", "m")


def test_task_seed_is_seedsequence_of_source_and_model():
    key = "model-key"
    digest = __import__("hashlib").sha256(f"synthetic:sharp\0{key}".encode()).digest()
    words = [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]
    expected = np.random.SeedSequence([7, *words]).generate_state(1, dtype=np.uint32)[0]
    assert task_seed(7, "synthetic:sharp", key) == int(expected)
    assert task_seed(7, "synthetic:sharp", key) != task_seed(8, "synthetic:sharp", key)
    assert task_seed(7, "synthetic:sharp", key) != task_seed(7, "synthetic:plastic", key)
    assert task_seed(7, "synthetic:sharp", key) != task_seed(7, "synthetic:sharp", "other")
    # files are identified by their absolute path, however they are written
    rel = os.path.relpath("/tmp/some.binary")
    assert source_key(rel) == "/tmp/some.binary"
    assert task_seed(0, rel, key) == task_seed(0, "/tmp/some.binary", key)


def test_tasks_seeds_do_not_depend_on_the_other_tasks():
    specs = [ModelSpec.parse("lambert+ggx"), ModelSpec.parse("lambert+beckmann")]
    options = FitOptions(seed=3)
    both = make_tasks(["synthetic:sharp", "synthetic:plastic"], specs, options)
    alone = make_tasks(["synthetic:plastic"], specs[1:], options)
    assert [(t.source, t.model) for t in both] == [
        ("synthetic:sharp", "lambert+ggx"),
        ("synthetic:sharp", "lambert+beckmann"),
        ("synthetic:plastic", "lambert+ggx"),
        ("synthetic:plastic", "lambert+beckmann"),
    ]
    assert len({t.seed for t in both}) == 4
    assert alone[0].seed == both[3].seed
    assert alone[0].fingerprint == both[3].fingerprint
    assert not any(t.options.progress for t in both)


def test_fingerprint_tracks_settings(tmp_path):
    spec = [ModelSpec.parse("lambert+ggx")]
    base = make_tasks(["synthetic:sharp"], spec, FitOptions())[0]
    assert make_tasks(["synthetic:sharp"], spec, FitOptions())[0].fingerprint == base.fingerprint
    for other in (
        make_tasks(["synthetic:sharp"], spec, FitOptions(max_steps=10))[0],
        make_tasks(["synthetic:sharp"], spec, FitOptions(seed=1))[0],
        make_tasks(["synthetic:sharp"], spec, FitOptions(), SourceOptions(synthetic_seed=4))[0],
        make_tasks(
            ["synthetic:sharp"], [ModelSpec.parse("lambert+ggx", fresnel="none")], FitOptions()
        )[0],
    ):
        assert other.fingerprint != base.fingerprint
    priors = tmp_path / "p.toml"
    priors.write_text('[priors.alpha]\nkind = "loguniform"\nlow = 1e-3\nhigh = 1\n')
    a = make_tasks(["synthetic:sharp"], spec, FitOptions(priors=str(priors)))[0]
    priors.write_text('[priors.alpha]\nkind = "loguniform"\nlow = 1e-2\nhigh = 1\n')
    b = make_tasks(["synthetic:sharp"], spec, FitOptions(priors=str(priors)))[0]
    assert a.fingerprint != b.fingerprint  # the priors file's contents, not its name
    json.dumps(a.fingerprint)


def test_same_model_twice_is_one_task():
    spec = ModelSpec.parse("lambert+ggx")
    assert (
        len(make_tasks(["synthetic:sharp"], [spec, ModelSpec.parse("ggx+lambert")], FitOptions()))
        == 1
    )
