"""The dask-jobqueue recipe of docs/quickstart.md, run as written (no SLURM needed).

The Python blocks of the "On a SLURM cluster" section are extracted and executed. The fast
test builds the documented ``SLURMCluster`` and reads its job script, with an ``sbatch`` on the
PATH that records any call (there must be none). The slow one also runs the second block
(``cluster.scale(jobs=...)``, the scheduler file) with a stand-in ``sbatch`` that runs each job
script as a local process group, as SLURM would on a node (the first two; the others stay
queued), then points ``batch`` at the
scheduler file and checks where and how the task ran.
"""

import contextlib
import io
import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from bayesbrdf.cli import main

QUICKSTART = Path(__file__).resolve().parents[2] / "docs" / "quickstart.md"
CHEAP = ["--model", "lambert+ggx", "--quick", "--max-steps", "60", "--walkers", "26",
         "--ensembles", "2", "--det-prior-weight", "0"]  # fmt: skip


def _blocks() -> list[str]:
    text = QUICKSTART.read_text()
    start = text.index("### On a SLURM cluster")
    end = text.index("\n## ", start)
    blocks = re.findall(r"```python\n(.*?)```", text[start:end], re.S)
    assert len(blocks) == 2, "expected two python blocks in the SLURM section"
    return blocks


@pytest.fixture
def fake_slurm(tmp_path, monkeypatch):
    """``sbatch`` and ``scancel`` on the PATH; ``mode`` "record" only logs, "run" runs the job."""
    pytest.importorskip("dask_jobqueue")
    import dask

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "sbatch-calls"
    jobs = tmp_path / "jobs"
    jobs.mkdir()
    home = tmp_path / "home"
    (home / "bayesbrdf" / ".venv" / "bin").mkdir(parents=True)
    # the documented prologue sources this; it marks the job's environment
    (home / "bayesbrdf" / ".venv" / "bin" / "activate").write_text("export FAKE_VENV_ACTIVE=1\n")
    (bin_dir / "sbatch").write_text(
        "#!/bin/bash\n"
        f'echo "$@" >> {calls}\n'
        '[ "$FAKE_SLURM_MODE" = run ] || { echo "sbatch: not on a cluster" >&2; exit 1; }\n'
        f"exec 9>{jobs}/lock; flock 9\n"  # jobs are submitted concurrently: one at a time
        f'n=$(ls {jobs} | grep -c "sh$"); script={jobs}/job-$n.sh; cp "$1" "$script"\n'
        # the first two jobs start, the others stay queued (a busy cluster)
        'if [ "$n" -ge 2 ]; then echo "Submitted batch job $((900000 + n))"; exit 0; fi\n'
        f'HOME={home} setsid bash "$script" </dev/null >"$script.log" 2>&1 9>&- &\n'
        f'echo $! >> {jobs}/pids\n'
        'echo "Submitted batch job $!"\n'
    )  # fmt: skip
    (bin_dir / "scancel").write_text(
        '#!/bin/bash\nfor id in "$@"; do kill -TERM -- "-$id" 2>/dev/null; done\nexit 0\n'
    )
    for f in bin_dir.iterdir():
        f.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.chdir(tmp_path)
    # the scheduler of the example listens on loopback only, without a dashboard
    with dask.config.set(
        {"jobqueue.slurm.scheduler-options": {"host": "127.0.0.1", "dashboard_address": ":0"}}
    ):
        state = {"calls": calls, "jobs": jobs, "home": home}
        yield state
    pids = jobs / "pids"
    for pid in pids.read_text().split() if pids.exists() else ():
        with contextlib.suppress(ProcessLookupError):
            os.killpg(int(pid), signal.SIGKILL)


def _run(block: str, namespace: dict) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, str(QUICKSTART), "exec"), namespace)
    return out.getvalue()


def test_the_documented_cluster_asks_for_one_thread_and_runs_the_prologue(fake_slurm):
    first, _ = _blocks()
    ns: dict = {}
    try:
        script = _run(first, ns)
    finally:
        if "cluster" in ns:
            ns["cluster"].close()
    assert script == ns["cluster"].job_script() + "\n"
    lines = script.splitlines()
    assert lines[0] == "#!/usr/bin/env bash"
    directives = [ln for ln in lines if ln.startswith("#SBATCH")]
    assert "#SBATCH -n 1" in directives and "#SBATCH --cpus-per-task=1" in directives
    assert "#SBATCH --mem=4G" in directives and "#SBATCH -t 04:00:00" in directives
    prologue = [
        "source $HOME/bayesbrdf/.venv/bin/activate",
        "export BAYESBRDF_DATA=$HOME/bayesbrdf-data",
        "export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1",
    ]
    (worker,) = [ln for ln in lines if "distributed.cli.dask_worker" in ln]
    # the prologue, in order, after the directives and before the worker starts
    at = [lines.index(p) for p in prologue]
    assert at == sorted(at) and max(map(lines.index, directives)) < at[0]
    assert at[-1] < lines.index(worker)
    assert re.search(r"--nthreads 1(\s|$)", worker) and "--nworkers" not in worker
    assert ns["cluster"].scheduler_address.startswith("tcp://127.0.0.1:")
    assert not fake_slurm["calls"].exists()  # building the cluster submits nothing


@pytest.mark.slow
def test_the_documented_recipe_runs_a_batch(fake_slurm, monkeypatch):
    monkeypatch.setenv("FAKE_SLURM_MODE", "run")
    first, second = _blocks()
    ns: dict = {}
    try:
        _run(first, ns)
        _run(second, ns)  # scale(jobs=8): two "jobs" run (local worker processes), six queue
        cluster, client = ns["cluster"], ns["client"]
        sched = Path("sched.json")
        assert json.loads(sched.read_text())["address"] == cluster.scheduler_address
        assert len(fake_slurm["calls"].read_text().splitlines()) == 8
        # what the prologue did is what each worker sees
        home = fake_slurm["home"]
        env = client.run(
            lambda: {k: os.environ.get(k) for k in ("BAYESBRDF_DATA", "FAKE_VENV_ACTIVE")}
        )
        assert env and all(
            e == {"BAYESBRDF_DATA": f"{home}/bayesbrdf-data", "FAKE_VENV_ACTIVE": "1"}
            for e in env.values()
        )
        out = Path("runs")
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            code = main(["batch", "synthetic:plastic", "--out", str(out),
                         "--scheduler-file", str(sched), "--json", *CHEAP])  # fmt: skip
        assert code == 0, stderr.getvalue()
        doc = json.loads(stdout.getvalue())
        assert doc["done"] == 1 and doc["executor"]["address"] == cluster.scheduler_address
        (task,) = json.loads((out / "batch.json").read_text())["tasks"]
        worker_pids = set(client.run(os.getpid).values())
        assert task["worker"]["pid"] in worker_pids and task["worker"]["plan_threads"] == 1
        assert task["worker"]["numba_threads"] == 1
    finally:
        if "client" in ns:
            ns["client"].close()
        if "cluster" in ns:
            ns["cluster"].close()  # scancel: the "jobs" end
    pids = [int(p) for p in (fake_slurm["jobs"] / "pids").read_text().split()]
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids)


def _alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_console_line_uses_the_scheduler_file_the_block_writes():
    text = QUICKSTART.read_text()
    section = text[text.index("### On a SLURM cluster") :]
    _, second = _blocks()
    written = re.search(r'write_scheduler_file\("([^"]+)"\)', second).group(1)
    assert f"bayesbrdf batch nbrdf:all --out runs/ --scheduler-file {written}" in section
