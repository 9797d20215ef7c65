"""The README's Python example runs as written (in a fresh folder, as a user would)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _example() -> str:
    text = README.read_text()
    section = text.split("## Python example", 1)
    assert len(section) == 2, "the README has no '## Python example' section"
    block = re.search(r"```python\n(.*?)```", section[1], re.S)
    assert block, "no python block under '## Python example'"
    return block.group(1)


def test_the_readme_example_is_short():
    lines = [ln for ln in _example().splitlines() if ln.strip()]
    assert 3 <= len(lines) <= 12


def test_the_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    code = _example()
    exec(compile(code, str(README), "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert "converged" in out
    written = [p for p in tmp_path.iterdir() if p.suffix in (".png", ".nc")]
    assert written and all(p.stat().st_size > 0 for p in written)
