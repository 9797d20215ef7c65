"""Running a batch on a local pool or a dask cluster, resumably (DESIGN §8, §10).

:func:`execute_batch` runs a list of :class:`~bayesbrdf.batch.tasks.Task` through an
:class:`~bayesbrdf.batch.executors.Executor` and keeps its output folder consistent at every
moment:

- ``NAME.nc``: the run of each finished task, written atomically by the task itself;
- ``summary.csv``: tidy, one row per source × model × parameter
  (:data:`~bayesbrdf.batch.tasks.SUMMARY_COLUMNS`; ``truth`` filled for synthetic sources), in
  task order;
- ``errors.csv``: source, model and the one-line error of each failed task;
- ``batch.json``: versions, settings, executor, counts and every task's status, seed and wall
  time.

The three tables are rewritten (atomically) after every finished task, so a killed batch leaves
complete files that agree with the runs present. A rerun skips every task whose ``.nc`` reads
back (:func:`bayesbrdf.inference.results.read_run`) with the same fingerprint, unless
``force``. A failing task (bad file, failed fit, dead worker) is recorded and never stops the
others.

Dead workers. A local pool breaks as a whole when one of its workers dies: every task in it is
resubmitted to a fresh pool, a task at most :data:`MAX_ATTEMPTS` times. On dask the scheduler
itself gives the tasks of a lost worker (killed, out of memory, its node or job gone) to the
others, a task at most ``distributed.scheduler.allowed-failures`` + 1 times (dask's default 3
+ 1); the runner sees only the finished future. Both are safe because a task is idempotent:
the same seed and settings give the same numbers wherever it runs, and its result file is
replaced atomically, so a rerun of a task whose first run wrote its file before its worker died
leaves one complete file.
"""

import contextlib
import csv
import datetime
import json
import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bayesbrdf.batch.tasks import (
    _NUMERIC,
    _TOKEN_FILE,
    BATCH_FORMAT,
    SUMMARY_COLUMNS,
    WAVELENGTH_COLUMNS,
    Task,
    TaskOutcome,
    _jsonable,
    _one_line,
    _rows_from_json,
    execute_task,
)
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.versions import package_versions

if TYPE_CHECKING:
    from bayesbrdf.batch.executors import Executor


__all__ = ["ERROR_COLUMNS", "MAX_ATTEMPTS", "BatchResult", "read_summary", "execute_batch"]

#: Columns of ``errors.csv``.
ERROR_COLUMNS = ("source", "model", "error")
#: Attempts of a task whose worker process died (a crash takes the whole local pool down).
MAX_ATTEMPTS = 3
_LOCK_FILE = ".batch.lock"


@dataclass
class BatchResult:
    """What :func:`execute_batch` did.

    Attributes
    ----------
    out_dir : pathlib.Path
    n_tasks : int
    done : list of str
        Names of the tasks complete now (computed or skipped).
    skipped : list of str
        Of those, the ones whose run was already there.
    failed : list of str
    elapsed_s : float
    nonfinite : list of str
        Tasks whose summary holds a NaN or infinite statistic.
    errors : dict
        Failed task name -> its one-line error.
    """

    out_dir: Path
    n_tasks: int
    done: list
    skipped: list
    failed: list
    elapsed_s: float
    nonfinite: list
    errors: dict = field(default_factory=dict)

    @property
    def summary_path(self) -> Path:
        """``DIR/summary.csv``."""
        return self.out_dir / "summary.csv"

    @property
    def errors_path(self) -> Path:
        """``DIR/errors.csv``."""
        return self.out_dir / "errors.csv"

    @property
    def manifest_path(self) -> Path:
        """``DIR/batch.json``."""
        return self.out_dir / "batch.json"


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for r in rows:
            writer.writerow([_cell(r.get(c)) for c in columns])


def read_summary(path: str | os.PathLike) -> list[dict]:
    """Read a ``summary.csv`` back: numbers as float (NaN for ``nan``), empty as None."""
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            row: dict[str, Any] = dict(r)
            for k in (*_NUMERIC, "truth"):
                if k in row:
                    row[k] = None if row[k] == "" else float(row[k])
            if "converged" in row:
                row["converged"] = row["converged"] == "True"
            out.append(row)
    return out


def _versions() -> dict[str, str]:
    return package_versions(
        ("numpy", "scipy", "numba", "emcee", "arviz-base", "arviz-stats", "xarray", "h5netcdf",
         "dask", "distributed", "tqdm")
    ) | {"python": sys.version.split()[0]}  # fmt: skip


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _has_nonfinite(rows: list[dict]) -> bool:
    return any(
        isinstance(r.get(k), float) and not math.isfinite(r[k])
        for r in rows
        for k in _NUMERIC
        if r.get(k) is not None
    )


@contextlib.contextmanager
def _folder_lock(out_dir: Path):
    import fcntl

    fh = open(out_dir / _LOCK_FILE, "a")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise BadInput(
                f"{out_dir}: another batch is writing into this folder; wait for it or give "
                "another --out"
            ) from None
        yield
    finally:
        fh.close()


def _reuse(task: Task, path: Path) -> tuple[TaskOutcome | None, str]:
    """A finished task's outcome from its result file, or None and why it must run."""
    from bayesbrdf.inference.results import read_run, run_info

    if not path.exists():
        return None, "new"
    try:
        if task.kind == "fit":
            batch = run_info(read_run(path)).get("batch") or {}
        else:
            batch = json.loads(path.read_text(encoding="utf-8")).get("batch") or {}
    except (BadInput, OSError, ValueError, AttributeError):
        return None, "unreadable"
    if batch.get("fingerprint") != task.fingerprint:
        return None, "settings changed"
    outcome = TaskOutcome(
        task.name,
        True,
        rows=_rows_from_json(batch.get("rows") or []),
        wall_s=float(batch.get("wall_s") or 0.0),
        written=True,
        info=batch.get("facts") or {},
    )
    return outcome, "complete"


class _State:
    """Everything the output files are made from."""

    def __init__(
        self, tasks: list[Task], out_dir: Path, settings: dict, executor_info: dict[str, Any]
    ) -> None:
        self.tasks = tasks
        self.out_dir = out_dir
        self.settings = settings
        self.executor = executor_info
        self.outcomes: dict[str, TaskOutcome] = {}
        self.status = {t.name: "pending" for t in tasks}
        self.reason: dict[str, str] = {}
        self.attempts = {t.name: 0 for t in tasks}
        self.created = _now()
        self.t0 = time.perf_counter()
        self.versions = _versions()

    def write(self, state: str) -> None:
        rows, errors, verdicts = [], [], {}
        for t in self.tasks:
            o = self.outcomes.get(t.name)
            if o is None:
                continue
            if not o.ok:
                errors.append({"source": t.source, "model": t.model, "error": o.error})
            elif t.kind == "wavelength":
                verdicts[t.source] = o.info.get("wavelength") or {}
            else:
                rows += o.rows
        columns: tuple[str, ...] = SUMMARY_COLUMNS
        if any(t.kind == "wavelength" for t in self.tasks):
            columns = (*SUMMARY_COLUMNS, *WAVELENGTH_COLUMNS)
            rows = [r | verdicts.get(r["source"], {}) for r in rows]
        _write_csv(self.out_dir / "summary.csv", columns, rows)
        _write_csv(self.out_dir / "errors.csv", ERROR_COLUMNS, errors)
        self.write_manifest(state)

    def counts(self) -> dict[str, int]:
        values = list(self.status.values())
        return {
            "tasks": len(values),
            "done": sum(v in ("done", "skipped") for v in values),
            "skipped": values.count("skipped"),
            "failed": values.count("failed"),
            "pending": sum(v in ("pending", "running") for v in values),
        }

    def write_manifest(self, state: str) -> None:
        tasks = []
        for t in self.tasks:
            o = self.outcomes.get(t.name)
            entry = {
                "name": t.name,
                "kind": t.kind,
                "source": t.source,
                "model": t.model,
                "file": t.filename,
                "seed": t.seed,
                "fingerprint": t.fingerprint,
                "status": self.status[t.name],
                "reason": self.reason.get(t.name),
                "attempts": self.attempts[t.name],
            }
            if o is not None:
                entry |= {
                    "wall_s": o.wall_s,
                    "worker": o.worker or None,
                    "error": o.error,
                    "traceback": o.traceback,
                    **{
                        k: o.info.get(k)
                        for k in ("fitted_model", "converged", "n_steps", "write_s")
                    },
                }
            tasks.append(entry)
        doc = {
            "format": BATCH_FORMAT,
            "status": state,
            "created_at": self.created,
            "updated_at": _now(),
            "elapsed_s": time.perf_counter() - self.t0,
            "versions": self.versions,
            "settings": self.settings,
            "executor": self.executor,
            "counts": self.counts(),
            "tasks": tasks,
        }
        path = self.out_dir / "batch.json"
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(_jsonable(doc), indent=2, allow_nan=False) + "\n")


def _is_pool_crash(exc: BaseException) -> bool:
    from concurrent.futures.process import BrokenProcessPool

    return isinstance(exc, BrokenProcessPool)


def execute_batch(
    tasks: Sequence[Task],
    out_dir: str | os.PathLike,
    executor: "Executor",
    *,
    force: bool = False,
    progress: bool = False,
    settings: dict | None = None,
    task_fn: Callable[[Task, str, str], TaskOutcome] = execute_task,
) -> BatchResult:
    """Run ``tasks`` on ``executor``, writing runs, ``summary.csv``, ``errors.csv``, ``batch.json``.

    Parameters
    ----------
    tasks : sequence of Task
        From :func:`make_tasks` (distinct names).
    out_dir : path
        An existing folder.
    executor : Executor
        Closed (with its tasks cancelled) if the batch is interrupted; otherwise left open.
    force : bool
        Recompute tasks whose run is already complete.
    progress : bool
        Show a progress bar on stderr.
    settings : dict, optional
        What the manifest records as the batch's settings (the command line's options).
    task_fn : callable
        ``task_fn(task, out_path, token) -> TaskOutcome``, run in the workers (default
        :func:`execute_task`; another picklable function for tests).

    Returns
    -------
    BatchResult

    Raises
    ------
    BadInput
        Another batch holds the folder's lock.
    KeyboardInterrupt
        After recording the interruption in ``batch.json``.
    """
    out_dir = Path(out_dir)
    tasks = list(tasks)
    with _folder_lock(out_dir):
        for stale in out_dir.glob(".*.tmp"):  # left by a killed batch; the lock says none runs
            stale.unlink(missing_ok=True)
        token = uuid.uuid4().hex
        with atomic_path(out_dir / _TOKEN_FILE) as tmp:
            tmp.write_text(token)
        state = _State(tasks, out_dir, settings or {}, executor.describe())
        todo = []
        for t in tasks:
            if force:
                state.reason[t.name] = "forced" if (out_dir / t.filename).exists() else "new"
                todo.append(t)
                continue
            outcome, why = _reuse(t, out_dir / t.filename)
            state.reason[t.name] = why
            if outcome is None:
                todo.append(t)
            else:
                state.outcomes[t.name] = outcome
                state.status[t.name] = "skipped"
        state.write("running")
        try:
            _run_todo(state, todo, executor, token, progress, task_fn)
        except BaseException:
            executor.close(cancel=True)
            for name, s in state.status.items():
                if s in ("pending", "running"):
                    state.status[name] = "interrupted"
            state.write("interrupted")
            raise
        state.write("complete")
    counts = state.counts()
    assert counts["pending"] == 0
    return BatchResult(
        out_dir=out_dir,
        n_tasks=len(tasks),
        done=[t.name for t in tasks if state.status[t.name] in ("done", "skipped")],
        skipped=[t.name for t in tasks if state.status[t.name] == "skipped"],
        failed=[t.name for t in tasks if state.status[t.name] == "failed"],
        elapsed_s=time.perf_counter() - state.t0,
        nonfinite=[
            t.name
            for t in tasks
            if t.name in state.outcomes and _has_nonfinite(state.outcomes[t.name].rows)
        ],
        errors={
            t.name: state.outcomes[t.name].error for t in tasks if state.status[t.name] == "failed"
        },
    )


def _run_todo(state, todo, executor, token, progress, task_fn) -> None:
    if not todo:
        return
    from tqdm import tqdm

    by_name = {t.name: t for t in todo}
    bar = tqdm(
        total=len(todo),
        unit="task",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
        desc="batch",
    )
    counts = {"done": 0, "failed": 0}

    def postfix():
        running = min(executor.n_workers, len(futures))
        bar.set_postfix_str(
            f"done {counts['done']} failed {counts['failed']} running {running}", refresh=True
        )

    def submit(t: Task):
        state.attempts[t.name] += 1
        state.status[t.name] = "running"
        fut = executor.submit(task_fn, t, str(state.out_dir / t.filename), token)
        futures[fut] = t.name

    futures: dict = {}

    def record(name: str, outcome: TaskOutcome) -> None:
        state.outcomes[name] = outcome
        state.status[name] = "done" if outcome.ok else "failed"
        counts["done" if outcome.ok else "failed"] += 1
        bar.update(1)

    try:
        for t in todo:
            submit(t)
        postfix()
        while futures:
            done, _ = executor.wait(list(futures), timeout=1.0)
            if not done:
                postfix()
                continue
            crashed = []
            for fut in done:
                name = futures.pop(fut)
                outcome = _collect(fut, name, state.out_dir / by_name[name].filename)
                if outcome is None:
                    crashed.append(name)
                else:
                    record(name, outcome)
            if crashed:
                # A dead worker breaks the whole local pool and every future in it: collect
                # them all, start a fresh pool and resubmit (a task at most MAX_ATTEMPTS times).
                deadline = time.monotonic() + 60.0
                while futures and time.monotonic() < deadline:
                    done, _ = executor.wait(list(futures), timeout=1.0)
                    for fut in done:
                        name = futures.pop(fut)
                        outcome = _collect(fut, name, state.out_dir / by_name[name].filename)
                        if outcome is None:
                            crashed.append(name)
                        else:
                            record(name, outcome)
                executor.restart()
                crashed += list(futures.values())  # none left, unless the pool hung
                futures.clear()
                for name in crashed:
                    if state.attempts[name] < MAX_ATTEMPTS:
                        submit(by_name[name])
                    else:
                        record(
                            name,
                            TaskOutcome(
                                name,
                                False,
                                error=f"worker process died {MAX_ATTEMPTS} times running this "
                                "task (a crash, or out of memory)",
                            ),
                        )
            state.write("running")
            postfix()
    finally:
        bar.close()


def _collect(fut, name: str, path: Path) -> TaskOutcome | None:
    """A finished future's outcome (its result file at ``path``); None if the local pool broke."""
    try:
        outcome = fut.result()
    except Exception as e:
        if _is_pool_crash(e):
            return None
        if type(e).__name__ == "KilledWorker":  # distributed's: every worker it ran on died
            n = getattr(e, "allowed_failures", None)
            tries = f"{n + 1} " if isinstance(n, int) else ""
            return TaskOutcome(
                name,
                False,
                error=f"dask worker process died {tries}times running this task (a crash, or out "
                "of memory; see the workers' logs)",
            )
        return TaskOutcome(name, False, error=f"worker failed: {_one_line(e)}")
    if not outcome.ok:
        return outcome
    if outcome.payload is not None:
        try:
            with atomic_path(path) as tmp:
                tmp.write_bytes(outcome.payload)
        except OSError as e:
            return TaskOutcome(name, False, error=f"cannot write {path}: {_one_line(e)}")
        outcome.payload = None
    elif not path.is_file():
        return TaskOutcome(name, False, error=f"the worker wrote {path}, but it is not there")
    return outcome
