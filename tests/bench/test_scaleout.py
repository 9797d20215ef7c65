"""``bench_scaleout``'s bookkeeping on one cheap task and one real one-thread dask worker."""

import json
import subprocess
from pathlib import Path

import pytest

from bayesbrdf.batch.executors import WORKER_ENV
from bayesbrdf.bench import scaleout
from bayesbrdf.core.errors import BadInput

CHEAP = ["--model", "lambert+ggx", "--quick", "--max-steps", "60", "--walkers", "26",
         "--ensembles", "2", "--det-prior-weight", "0"]  # fmt: skip


@pytest.mark.slow  # 55 s at load 11 on 2 cores: a scheduler, a worker and a batch command start
def test_one_task_on_one_worker(tmp_path):
    pytest.importorskip("distributed")
    lines = []
    result = scaleout.bench_scaleout(
        ["synthetic:plastic"], tmp_path / "bench", workers=(1,), batch_args=CHEAP, log=lines.append
    )
    assert result["benchmark"] == "scaleout" and result["n_tasks"] == 1
    (run,) = result["runs"]
    assert (run["workers"], run["done"], run["failed"], run["workers_used"]) == (1, 1, 0, 1)
    assert run["tasks_per_hour"] == pytest.approx(3600.0 / run["wall_s"], rel=1e-12)
    assert 0 < run["task_wall_s"] < run["wall_s"]  # the task's own time is inside the command's
    assert run["busy_fraction"] == pytest.approx(run["task_wall_s"] / run["wall_s"], rel=1e-12)
    assert result["ratio_at_equal_task_speed"] is None
    assert result["ratio"] is None and result["same_summaries"] is True
    other = run["other_cpu_fraction"]
    assert other is None or 0.0 <= other <= 1.0
    root = Path(scaleout.__file__).resolve().parents[2]
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert result["commit"].split("+")[0] == head
    # the batch ran through the scheduler file on the benchmark's worker, single-threaded
    manifest = json.loads((Path(run["out"]) / "batch.json").read_text())
    assert manifest["executor"]["kind"] == "dask" and manifest["executor"]["workers"] == 1
    assert manifest["executor"]["address"] == run["scheduler"]
    assert run["scheduler"].startswith("tcp://127.0.0.1:")
    (task,) = manifest["tasks"]
    assert task["status"] == "done" and task["worker"]["plan_threads"] == 1
    assert task["worker"]["env"] == WORKER_ENV and task["worker"]["numba_threads"] == 1
    assert task["wall_s"] == pytest.approx(run["task_wall_s"])
    # the processes are gone and the text names the figures
    assert any("1 worker(s) registered" in line for line in lines)
    text = scaleout.scaleout_text(result)
    assert "1 worker(s)" in text and f"{run['tasks_per_hour']:.1f} tasks/h" in text


@pytest.mark.parametrize(
    "kwargs, message",
    [({"sources": []}, "at least one source"), ({"workers": (0, 2)}, "positive integers"),
     ({"batch_args": ["--jobs", "2"]}, "--jobs is set by the benchmark"),
     ({"batch_args": ["--out=x"]}, "--out=x is set by the benchmark")],
)  # fmt: skip
def test_bad_arguments_are_refused_before_any_work(tmp_path, kwargs, message):
    kwargs = {"sources": ["synthetic:plastic"], **kwargs}
    with pytest.raises(BadInput, match=message):
        scaleout.bench_scaleout(out_dir=tmp_path / "bench", **kwargs)
    assert not (tmp_path / "bench").exists()
