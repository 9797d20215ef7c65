"""``bayesbrdf bench inclusion`` and ``bench scaleout`` from the command line."""

import json

import pytest

from bayesbrdf.cli import main


def test_too_few_materials_is_one_line_and_writes_nothing(tmp_path, capsys):
    code = main(["bench", "inclusion", "--n", "1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "n must be an integer >= 2" in err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_quick_inclusion_writes_the_table_the_json_and_the_figure(tmp_path, capsys):
    code = main(["bench", "inclusion", "--quick", "--out", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["n"] == 2
    rows = (tmp_path / "inclusion_roc.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2 * 4  # header, 2 materials x 2 classes x 4 ways
    saved = json.loads((tmp_path / "inclusion_roc.json").read_text())
    assert saved["operating_point"] == out["operating_point"]
    assert saved["rule_before"]["min_cells"] == 200
    assert (tmp_path / "inclusion_roc.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("workers", "message"), [("a", "give cluster sizes such as 1,2"), ("0", "positive integers")]
)
def test_bad_scaleout_workers_are_one_line_before_any_cluster(tmp_path, capsys, workers, message):
    out = tmp_path / "so"
    code = main(["bench", "scaleout", "--workers", workers, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0] and not out.exists()
