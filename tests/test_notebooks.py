"""Every notebook runs end to end in quick mode (``BAYESBRDF_QUICK=1``) and shows figures.

The notebooks are executed by ``scripts/run_notebooks.py`` with a kernel that is this test's
own interpreter (no registered Jupyter kernel needed). Figures go to a temporary folder: a test
run never rewrites the committed notebooks or ``results/figures``.
"""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Notebooks that read the shared reference data (nbrdf: sources).
NEEDS_DATA = {"01_derivative_test", "03_wavelength"}


def _runner():
    spec = importlib.util.spec_from_file_location(
        "run_notebooks", ROOT / "scripts" / "run_notebooks.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


RUNNER = _runner()
PATHS = RUNNER.notebook_paths()


def _snapshot():
    files = [*(ROOT / "notebooks").glob("*"), *(ROOT / "results" / "figures").glob("*")]
    return {p: p.stat().st_mtime_ns for p in files}


def test_there_are_four_notebooks():
    assert [p.stem for p in PATHS] == [
        "01_derivative_test",
        "02_posterior_synthetic",
        "03_wavelength",
        "04_accuracy_vs_time",
    ]


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_runs_quick(path, tmp_path, request):
    if path.stem in NEEDS_DATA:
        request.getfixturevalue("data_dir")  # skips without BAYESBRDF_DATA
    before = _snapshot()
    figures = tmp_path / "figures"
    figures.mkdir()
    nb = RUNNER.execute_notebook(path, quick=True, figures=figures, timeout=900)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert images, f"{path.name} shows no image"
    written = sorted(p.name for p in figures.glob("*.png"))
    assert written and all(p.startswith(path.stem[:2] + "_") for p in written)
    assert len(images) >= len(written)  # every figure written is also shown
    assert _snapshot() == before  # nothing committed was touched
