"""The notebooks: stored without outputs, written against ``import bayesbrdf as bb``, and each runs
end to end in quick mode (``BAYESBRDF_QUICK=1``) showing its figures without writing any file.

They are executed by ``scripts/run_notebooks.py`` with a kernel that is this test's own
interpreter (no registered Jupyter kernel needed). The figures are the plot functions' returned
figures, displayed in the notebook: nothing is written to disk, and a run never touches the
committed notebooks or ``results/``.
"""

import importlib.util
from pathlib import Path

import nbformat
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
    """Every file under notebooks/ and results/ with its modification time."""
    files = [p for d in ("notebooks", "results") for p in (ROOT / d).rglob("*") if p.is_file()]
    return {p: p.stat().st_mtime_ns for p in files}


def _code(nb) -> str:
    return "\n".join(c.source for c in nb.cells if c.cell_type == "code")


def test_there_are_four_notebooks():
    assert [p.stem for p in PATHS] == [
        "01_derivative_test",
        "02_posterior_synthetic",
        "03_wavelength",
        "04_accuracy_vs_time",
    ]


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_is_stored_without_outputs_and_uses_the_public_api(path):
    nb = nbformat.read(path, as_version=4)
    assert not RUNNER.has_outputs(nb), f"{path.name}: run scripts/run_notebooks.py --clear"
    assert path.stat().st_size < 100_000
    code = _code(nb)
    assert "import bayesbrdf as bb" in code
    assert "bb.plots." in code
    for old in ("path=", "savefig", "Image(filename", "plots.domain", "BAYESBRDF_FIGURES"):
        assert old not in code, f"{path.name} still has {old!r}"


def test_clear_outputs_strips_what_a_run_leaves():
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("1")])
    nb.cells[0].outputs = [nbformat.v4.new_output("stream", text="1")]
    nb.cells[0].execution_count = 3
    assert RUNNER.has_outputs(nb)
    assert not RUNNER.has_outputs(RUNNER.clear_outputs(nb))


@pytest.mark.parametrize("path", PATHS, ids=[p.stem for p in PATHS])
def test_notebook_runs_quick_and_shows_its_figures(path, request):
    if path.stem in NEEDS_DATA:
        request.getfixturevalue("data_dir")  # skips without BAYESBRDF_DATA
    before = _snapshot()
    nb = RUNNER.execute_notebook(path, quick=True, timeout=900)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert images, f"{path.name} shows no image"
    n_plots = _code(nb).count("bb.plots.plot_")
    assert len(images) >= n_plots  # every figure drawn is shown (some cells draw in a loop)
    assert _snapshot() == before  # no PNG written, nothing committed touched
