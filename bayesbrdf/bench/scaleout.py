"""The scale-out benchmark: ``batch`` throughput on 1 and 2 one-thread dask workers (DESIGN §8).

For each worker count N in ``workers``, :func:`bench_scaleout` starts a real cluster as separate
processes, as on a machine room's nodes (:func:`start_dask_processes`): one
``dask scheduler --scheduler-file F`` and N ``dask worker --scheduler-file F --nthreads 1
--nworkers 1 --no-nanny`` (no nanny: a worker is one process that nothing restarts behind the
benchmark's back), each started with :data:`~bayesbrdf.batch.executors.WORKER_ENV` in its
environment (numba, BLAS and OpenMP single-threaded from the first import; every task also
calls :func:`~bayesbrdf.batch.executors.single_threaded`). Once the N workers are registered it
runs the same task list through ``bayesbrdf batch SOURCES --out DIR/workers-N --scheduler-file F
--force ARGS`` as a subprocess and times the whole command. Throughput is tasks per hour of that
wall time; ``ratio`` is the throughput of the largest N over the smallest's (the target for 2
over 1 is >= 1.8 on 2 cores).

Other processes on a shared machine slow the measurement down; the result records, per run, the
load average before and its maximum during the run (sampled every second from
``/proc/loadavg``), and ``other_cpu_fraction``: the CPU time that processes other than the
benchmark's own (scheduler, workers, batch client) used during the run, as a fraction of
``wall × CPUs`` (from ``/proc/stat`` and ``/proc/PID/stat``; None where ``/proc`` is absent).
A run with ``other_cpu_fraction`` above a few per cent was disturbed and is worth repeating;
``ratio_at_equal_task_speed`` separates the cluster's own losses (dispatch, the last task's
tail) from a slowdown of the tasks themselves.

Importing this module is light (standard library only); distributed is imported by the
functions that need it.
"""

import contextlib
import datetime
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bayesbrdf.batch.executors import WORKER_ENV
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.versions import git_commit

__all__ = [
    "DEFAULT_BATCH_ARGS",
    "DEFAULT_SOURCES",
    "DaskProcesses",
    "bench_scaleout",
    "start_dask_processes",
    "stop_dask_processes",
    "dask_processes",
    "scaleout_text",
]

#: Default task list: 4 synthetic presets × 2 models, ``--quick`` sampling with 4 ensembles and
#: at most 1000 steps (8 tasks of about 20-90 s each on one thread; a few stop early, converged).
DEFAULT_SOURCES = (
    "synthetic:plastic",
    "synthetic:metal-no-diffraction",
    "synthetic:sharp",
    "synthetic:metal-diffraction",
)
DEFAULT_BATCH_ARGS = (
    "--model", "lambert+ggx", "--model", "lambert+beckmann",
    "--quick", "--ensembles", "4", "--max-steps", "1000",
)  # fmt: skip


def _executable(name: str) -> str:
    """A console script of this environment (``dask``, ``bayesbrdf``), else one on PATH."""
    beside = Path(sys.executable).with_name(name)
    if beside.exists():
        return str(beside)
    found = shutil.which(name)
    if found is None:
        raise BadInput(f"the '{name}' command is not installed; pip install 'dask[distributed]'")
    return found


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class DaskProcesses:
    """A dask scheduler and its workers, each a process of its own (its own process group).

    Attributes
    ----------
    folder : pathlib.Path
        Where the scheduler file and the workers' local directories are.
    scheduler_file : pathlib.Path
        The file the scheduler wrote (its ``address`` is what clients connect to).
    scheduler : subprocess.Popen
    workers : list of subprocess.Popen
        With ``--no-nanny`` each is the worker itself: SIGKILL of its pid kills the worker.
    names : list of str
        The workers' ``--name`` (``w0``, ``w1``, ...), as the scheduler reports them.
    """

    folder: Path
    scheduler_file: Path
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen] = field(default_factory=list)
    names: list[str] = field(default_factory=list)

    @property
    def address(self) -> str:
        """The scheduler's address, from its scheduler file."""
        return str(json.loads(self.scheduler_file.read_text())["address"])

    def pids(self) -> list[int]:
        """Process ids of the scheduler and the workers still running."""
        return [p.pid for p in (self.scheduler, *self.workers) if p.poll() is None]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stop(proc: subprocess.Popen, timeout: float) -> None:
    if not _group_alive(proc.pid):
        proc.poll()
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout)
    deadline = time.monotonic() + timeout  # children of the group (none without a nanny)
    while _group_alive(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if _group_alive(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


def stop_dask_processes(cluster: DaskProcesses, timeout: float = 20.0) -> None:
    """Stop the workers, then the scheduler: SIGTERM to each group, SIGKILL after ``timeout`` s."""
    for proc in (*cluster.workers, cluster.scheduler):
        _stop(proc, timeout)


def start_dask_processes(
    n_workers: int,
    folder: str | os.PathLike,
    *,
    env: dict[str, str] | None = None,
    timeout: float = 60.0,
    log: Callable[[str], None] | None = None,
) -> DaskProcesses:
    """Start ``dask scheduler`` and ``n_workers`` one-thread ``dask worker`` processes.

    Every process listens on 127.0.0.1 only and has no dashboard; each is the leader of a new
    process group (so :func:`stop_dask_processes` stops it with whatever it started).

    Parameters
    ----------
    n_workers : int
        Number of worker processes, each ``--nthreads 1 --nworkers 1 --no-nanny``.
    folder : path
        An existing folder for the scheduler file, the workers' local directories and the
        processes' logs (``scheduler.log``, ``w0.log``, ...).
    env : dict, optional
        The processes' environment (default: this one's); :data:`WORKER_ENV` is added.
    timeout : float
        Seconds to wait for the scheduler file and then for every worker to register.
    log : callable, optional
        Called with a line per stage.

    Returns
    -------
    DaskProcesses

    Raises
    ------
    BadInput
        ``n_workers < 1``.
    RuntimeError
        The scheduler or a worker did not come up within ``timeout`` (everything started is
        stopped first; the message names the log to read).
    """
    if int(n_workers) != n_workers or n_workers < 1:
        raise BadInput(f"n_workers={n_workers}: must be a positive integer")
    folder = Path(folder)
    env = {**(os.environ if env is None else env), **WORKER_ENV}
    dask = _executable("dask")
    sched_file = folder / "scheduler.json"
    sched_file.unlink(missing_ok=True)

    def popen(argv: list[str], log_name: str) -> subprocess.Popen:
        with open(folder / log_name, "ab") as fh:
            return subprocess.Popen(
                argv,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    scheduler = popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(_free_port()),
         "--dashboard-address", ":0", "--scheduler-file", str(sched_file)],
        "scheduler.log",
    )  # fmt: skip
    cluster = DaskProcesses(folder, sched_file, scheduler)
    try:
        deadline = time.monotonic() + timeout
        while not _scheduler_file_ready(sched_file):
            if scheduler.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(
                    f"the dask scheduler did not start; see {folder / 'scheduler.log'}"
                )
            time.sleep(0.1)
        if log is not None:
            log(f"scaleout: scheduler at {cluster.address}")
        for i in range(n_workers):
            name = f"w{i}"
            local = folder / f"{name}-space"
            local.mkdir(exist_ok=True)
            cluster.workers.append(
                popen(
                    [
                        dask,
                        "worker",
                        "--scheduler-file",
                        str(sched_file),
                        "--name",
                        name,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--no-nanny",
                        "--host",
                        "127.0.0.1",
                        "--dashboard-address",
                        ":0",
                        "--local-directory",
                        str(local),
                    ],
                    f"{name}.log",
                )  # fmt: skip
            )
            cluster.names.append(name)
        _wait_for_workers(cluster, n_workers, deadline)
        if log is not None:
            log(f"scaleout: {n_workers} worker(s) registered")
    except BaseException:
        stop_dask_processes(cluster)
        raise
    return cluster


def _scheduler_file_ready(path: Path) -> bool:
    try:
        return bool(json.loads(path.read_text()).get("address"))
    except (OSError, ValueError):
        return False


def _wait_for_workers(cluster: DaskProcesses, n: int, deadline: float) -> None:
    from distributed import Client

    with Client(cluster.address, timeout=30, set_as_default=False) as client:
        while len(client.scheduler_info().get("workers", {})) < n:
            dead = [
                name
                for name, p in zip(cluster.names, cluster.workers, strict=True)
                if p.poll() is not None
            ]
            if dead or time.monotonic() > deadline:
                which = dead[0] if dead else cluster.names[-1]
                raise RuntimeError(
                    f"{n} dask worker(s) did not register; see {cluster.folder / (which + '.log')}"
                )
            time.sleep(0.2)


@contextlib.contextmanager
def dask_processes(
    n_workers: int,
    folder: str | os.PathLike,
    *,
    env: dict[str, str] | None = None,
    timeout: float = 60.0,
    log: Callable[[str], None] | None = None,
) -> Iterator[DaskProcesses]:
    """:func:`start_dask_processes` as a context: the processes are stopped on leaving it."""
    cluster = start_dask_processes(n_workers, folder, env=env, timeout=timeout, log=log)
    try:
        yield cluster
    finally:
        stop_dask_processes(cluster)


# ---- what the machine did meanwhile -----------------------------------------------------------


def _clock_ticks() -> int:
    try:
        return int(os.sysconf("SC_CLK_TCK"))
    except (AttributeError, ValueError, OSError):
        return 100


def _busy_ticks() -> int | None:
    """CPU ticks of the whole machine spent not idle (``/proc/stat``), or None."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return None
    values = [int(v) for v in first[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)  # idle + iowait
    guest = sum(values[8:10]) if len(values) > 9 else 0  # already counted in user/nice
    return sum(values) - idle - guest


def _process_ticks(pid: int) -> int | None:
    """CPU ticks of a process and its waited-for children (``/proc/PID/stat``), or None."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return sum(int(v) for v in fields[11:15])  # utime stime cutime cstime


def _loadavg() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


class _LoadSampler:
    """The 1-minute load average, sampled every ``interval`` s in a thread."""

    def __init__(self, interval: float = 1.0) -> None:
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._interval = interval
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            value = _loadavg()
            if value is not None:
                self.samples.append(value)

    def __enter__(self) -> "_LoadSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:
        cpus = os.cpu_count() or 1
    return {
        "host": socket.gethostname(),
        "cpu": cpu,
        "cpus": cpus,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


# ---- the benchmark ----------------------------------------------------------------------------


def _run_batch(
    argv: list[str], env: dict[str, str], cluster: DaskProcesses, log_path: Path
) -> dict[str, Any]:
    """Run one batch command; its wall time, exit code and the machine's load meanwhile."""
    ours_before = {pid: _process_ticks(pid) for pid in cluster.pids()}
    busy_before = _busy_ticks()
    children_before = os.times()
    load_before = _loadavg()
    with _LoadSampler() as sampler, open(log_path, "wb") as fh:
        t0 = time.perf_counter()
        proc = subprocess.run(argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=fh, check=False)  # fmt: skip
        wall = time.perf_counter() - t0
    busy_after = _busy_ticks()
    ours_after = {pid: _process_ticks(pid) for pid in ours_before}
    children_after = os.times()
    other = None
    if busy_before is not None and busy_after is not None:
        tck = _clock_ticks()
        ours = (
            sum(
                (ours_after[p] or 0) - (ours_before[p] or 0)
                for p in ours_before
                if ours_before[p] is not None
            )
            / tck
        )
        ours += (children_after.children_user - children_before.children_user) + (
            children_after.children_system - children_before.children_system
        )
        machine = (busy_after - busy_before) / tck
        cpus = _machine()["cpus"]
        other = max(0.0, machine - ours) / (wall * cpus) if wall > 0 else None
    return {
        "returncode": proc.returncode,
        "stdout": proc.stdout.decode(errors="replace"),
        "wall_s": wall,
        "loadavg_before": load_before,
        "loadavg_max": max(sampler.samples, default=load_before),
        "loadavg_mean": (sum(sampler.samples) / len(sampler.samples)) if sampler.samples else None,
        "other_cpu_fraction": other,
    }


def bench_scaleout(
    sources: Sequence[str] = DEFAULT_SOURCES,
    out_dir: str | os.PathLike = "scaleout",
    *,
    workers: Sequence[int] = (1, 2),
    batch_args: Sequence[str] = DEFAULT_BATCH_ARGS,
    env: dict[str, str] | None = None,
    timeout: float = 60.0,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Time the same ``batch`` on clusters of each size in ``workers``; tasks/hour and ratio.

    Parameters
    ----------
    sources : sequence of str
        The batch's sources (any ``batch`` SOURCE: ``synthetic:``, ``nbrdf:``, files).
    out_dir : path
        Created if absent. Each run writes into ``OUT/workers-N/`` (its ``runs/``, the batch's
        ``batch.log``, the cluster's logs); ``--force`` makes every run compute every task.
    workers : sequence of int
        Cluster sizes, one run each, in this order (default 1 then 2).
    batch_args : sequence of str
        The batch's other options (model, sampling), e.g. ``["--model", "lambert+ggx",
        "--quick"]``. ``--out``, ``--jobs``, ``--scheduler``, ``--scheduler-file`` and
        ``--force`` are the benchmark's own.
    env : dict, optional
        Environment of the cluster and the batch (default: this process's; it must let the
        workers find ``BAYESBRDF_DATA`` for ``nbrdf:`` sources).
    timeout : float
        Seconds for the cluster to come up.
    log : callable, optional
        Called with a line per stage (``print`` to stderr, for instance).

    Returns
    -------
    dict
        ``benchmark`` ("scaleout"), ``date`` (UTC), ``commit``, ``machine`` (host, cpu, cpus,
        python, platform), ``sources``, ``batch_args``, ``n_tasks``, ``runs`` (per cluster
        size: ``workers``, ``wall_s``, ``tasks_per_hour``, ``done``, ``failed``,
        ``task_wall_s`` (sum of the tasks' own wall times, from ``batch.json``),
        ``busy_fraction`` (``task_wall_s / (workers × wall_s)``: how much of the time the
        workers spent inside tasks),
        ``workers_used`` (distinct worker processes that ran a task), ``loadavg_before``,
        ``loadavg_max``, ``loadavg_mean``, ``other_cpu_fraction``, ``scheduler`` (its address),
        ``out``), ``ratio``
        (tasks/hour of the last run over the first's; None with one run),
        ``ratio_at_equal_task_speed`` (the ratio of ``workers × busy_fraction``: what ``ratio``
        would be if a task took as long in both runs, i.e. the dispatch and tail losses alone,
        without what other load or the workers' contention for memory did to each task's
        speed), ``same_summaries``
        (every run's ``summary.csv`` identical: the numbers do not depend on the cluster) and
        ``command`` (the batch command line of the first run).

    Raises
    ------
    BadInput
        No sources, a worker count below 1, or a reserved option in ``batch_args``.
    RuntimeError
        A batch run exited with an error (the message names its log).
    """
    sources = [str(s) for s in sources]
    counts = [int(n) for n in workers]
    if not sources:
        raise BadInput("scaleout: give at least one source")
    if not counts or min(counts) < 1 or any(int(n) != n for n in workers):
        raise BadInput(f"scaleout: workers={list(workers)}: give positive integers, e.g. 1,2")
    reserved = {"--out", "--jobs", "--scheduler", "--scheduler-file", "--force", "--json"}
    bad = [a for a in batch_args if a.split("=", 1)[0] in reserved]
    if bad:
        raise BadInput(f"scaleout: {bad[0]} is set by the benchmark; leave it out of batch_args")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ if env is None else env)
    bayesbrdf = _executable("bayesbrdf")
    result: dict[str, Any] = {
        "benchmark": "scaleout",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": git_commit(),
        "machine": _machine(),
        "sources": sources,
        "batch_args": list(batch_args),
        "n_tasks": None,
        "runs": [],
    }
    summaries = []
    for n in counts:
        folder = out_dir / f"workers-{n}"
        if folder.exists():
            shutil.rmtree(folder)
        runs = folder / "runs"
        runs.mkdir(parents=True)
        with dask_processes(n, folder, env=env, timeout=timeout, log=log) as cluster:
            argv = [
                bayesbrdf, "batch", *sources, "--out", str(runs),
                "--scheduler-file", str(cluster.scheduler_file),
                "--force", "--json", "-q", *batch_args,
            ]  # fmt: skip
            if result.get("command") is None:
                result["command"] = " ".join(argv[1:])
            if log is not None:
                log(f"scaleout: batch of {len(sources)} source(s) on {n} worker(s)")
            run = _run_batch(argv, env, cluster, folder / "batch.log")
            address = cluster.address
        if run["returncode"] not in (0, 1):
            raise RuntimeError(
                f"scaleout: the batch on {n} worker(s) exited with {run['returncode']}; see "
                f"{folder / 'batch.log'}"
            )
        manifest = json.loads((runs / "batch.json").read_text())
        tasks = manifest["tasks"]
        result["n_tasks"] = len(tasks)
        done = sum(t["status"] == "done" for t in tasks)
        entry = {
            "workers": n,
            "wall_s": run["wall_s"],
            "tasks_per_hour": 3600.0 * done / run["wall_s"],
            "done": done,
            "failed": sum(t["status"] == "failed" for t in tasks),
            "task_wall_s": sum(float(t.get("wall_s") or 0.0) for t in tasks),
            "busy_fraction": None,
            "workers_used": len(
                {(t["worker"]["host"], t["worker"]["pid"]) for t in tasks if t.get("worker")}
            ),
            **{k: run[k] for k in ("loadavg_before", "loadavg_max", "loadavg_mean")},
            "other_cpu_fraction": run["other_cpu_fraction"],
            "scheduler": address,
            "out": str(runs),
        }
        entry["busy_fraction"] = entry["task_wall_s"] / (n * run["wall_s"])
        result["runs"].append(entry)
        summaries.append((runs / "summary.csv").read_text())
        if log is not None:
            log(
                f"scaleout: {n} worker(s): {done} tasks in {run['wall_s']:.1f} s, "
                f"{entry['tasks_per_hour']:.0f} tasks/h"
            )
    first, last = result["runs"][0], result["runs"][-1]
    result["ratio"] = (
        last["tasks_per_hour"] / first["tasks_per_hour"]
        if len(result["runs"]) > 1 and first["tasks_per_hour"] > 0
        else None
    )
    result["ratio_at_equal_task_speed"] = (
        (last["workers"] * last["busy_fraction"]) / (first["workers"] * first["busy_fraction"])
        if len(result["runs"]) > 1 and first["busy_fraction"] > 0
        else None
    )
    result["same_summaries"] = all(s == summaries[0] for s in summaries)
    return result


def scaleout_text(result: dict[str, Any]) -> str:
    """A few lines for the terminal: one per cluster size, then the ratio."""
    m = result["machine"]
    lines = [
        f"scaleout: {result['n_tasks']} tasks on {m['cpus']} CPUs ({m['cpu']}), "
        f"commit {result['commit']}, {result['date']}"
    ]
    for r in result["runs"]:
        other = r["other_cpu_fraction"]
        lines.append(
            f"  {r['workers']} worker(s): {r['wall_s']:8.1f} s  {r['tasks_per_hour']:8.1f} tasks/h"
            f"  (done {r['done']}, failed {r['failed']}; load {r['loadavg_before']} -> max "
            f"{r['loadavg_max']}; other processes "
            f"{'n/a' if other is None else f'{100 * other:.1f} %'} of the CPUs)"
        )
    if result["ratio"] is not None:
        lines.append(
            f"  throughput ratio {result['runs'][-1]['workers']}/{result['runs'][0]['workers']}:"
            f" {result['ratio']:.2f} ({result['ratio_at_equal_task_speed']:.2f} at equal task"
            f" speed); summaries identical: {result['same_summaries']}"
        )
    return "\n".join(lines)
