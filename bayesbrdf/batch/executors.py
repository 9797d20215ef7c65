"""Where batch tasks run: a local process pool or a dask.distributed cluster, behind one interface.

An :class:`Executor` takes a picklable function and its arguments (:meth:`Executor.submit`),
hands back a future, and says which futures have finished (:meth:`Executor.wait`,
:meth:`Executor.as_completed`). Two implementations:

- :class:`LocalPool`: a :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn``
  start method (no inherited locks or thread pools). Every worker is single-threaded: the
  variables of :data:`WORKER_ENV` are set in the environment each worker process *starts*
  with (so they hold before it imports numpy or numba), and the initializer calls
  :func:`bayesbrdf.evaluation.plan.set_num_threads` with 1.
- :class:`DaskExecutor`: a :class:`distributed.Client` connected to a running scheduler
  (``tcp://HOST:PORT``), or to a :class:`distributed.LocalCluster` it starts (``local:N``:
  processes, N workers, one thread each, :data:`WORKER_ENV` in the workers' environment).
  Workers of a remote cluster were started by someone else; tasks call
  :func:`single_threaded` themselves, which limits the plan's threads.

:func:`parse_scheduler` and :func:`check_scheduler` validate an address before any work starts
(:class:`~bayesbrdf.core.errors.BadInput`, naming the address). Importing this module is light:
dask is imported only when a :class:`DaskExecutor` is made.
"""

import abc
import concurrent.futures
import contextlib
import json
import logging
import multiprocessing
import os
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast
from urllib.parse import urlsplit

from bayesbrdf.core.errors import BadInput

if TYPE_CHECKING:
    from distributed import Client, LocalCluster

__all__ = [
    "CONNECT_TIMEOUT_S",
    "DaskExecutor",
    "Executor",
    "LocalPool",
    "WORKER_ENV",
    "check_scheduler",
    "make_executor",
    "parse_scheduler",
    "read_scheduler_file",
    "single_threaded",
    "worker_info",
]

#: Thread counts of the numerical libraries in a batch worker: one fit per core.
WORKER_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}
#: Seconds allowed to reach a scheduler before the batch is refused.
CONNECT_TIMEOUT_S = 5.0
_SCHEMES = ("tcp", "tls")


def single_threaded() -> None:
    """Make this process run fits on one thread (batch workers call it before each task).

    Sets :data:`WORKER_ENV` (effective for libraries not loaded yet), the plan's thread count
    and, if numba is loaded already, its parallel regions' thread count (both effective at
    once).
    """
    import sys

    os.environ.update(WORKER_ENV)
    from bayesbrdf.evaluation.plan import set_num_threads

    set_num_threads(1)
    numba = sys.modules.get("numba")
    if numba is not None:  # loaded before NUMBA_NUM_THREADS was set (a long-lived dask worker)
        numba.set_num_threads(1)


def worker_info() -> dict[str, Any]:
    """Where a task runs and how many threads it may use (for the manifest and the tests)."""
    import sys

    from bayesbrdf.evaluation.plan import get_num_threads

    numba = sys.modules.get("numba")
    return {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "plan_threads": get_num_threads(),
        "numba_threads": int(numba.config.NUMBA_NUM_THREADS) if numba is not None else None,
        "env": {k: os.environ.get(k) for k in WORKER_ENV},
    }


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """Set :data:`WORKER_ENV` in this process while worker processes are spawned."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class Executor(abc.ABC):
    """Runs picklable functions somewhere and reports when they finish.

    Attributes
    ----------
    kind : str
        ``"local"`` or ``"dask"``.
    n_workers : int
        How many tasks run at once.
    address : str or None
        The scheduler address (dask) or None (local pool).
    """

    kind: str = ""
    n_workers: int = 1
    address: str | None = None

    @abc.abstractmethod
    def submit(self, fn: Callable, /, *args: Any) -> Any:
        """Schedule ``fn(*args)``; return a future (``result()``, ``exception()``, ``done()``)."""

    @abc.abstractmethod
    def wait(self, futures: Iterable, timeout: float | None = None) -> tuple[set, set]:
        """Block until one of ``futures`` is done or ``timeout`` s pass; return (done, not done)."""

    def as_completed(self, futures: Iterable, poll_s: float = 1.0) -> Iterator:
        """Yield ``futures`` as they finish, in completion order."""
        pending = set(futures)
        while pending:
            done, pending = self.wait(pending, timeout=poll_s)
            yield from done

    def describe(self) -> dict[str, Any]:
        """Kind, workers and address, for the manifest."""
        return {"kind": self.kind, "workers": self.n_workers, "address": self.address}

    def restart(self) -> None:  # noqa: B027 (a no-op unless the workers can break as a whole)
        """Start afresh after the workers broke as a whole (the local pool); no-op otherwise."""

    @abc.abstractmethod
    def close(self, cancel: bool = False) -> None:
        """Release the workers; with ``cancel``, drop queued tasks and stop running ones."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(cancel=exc_type is not None)


#: Seconds between a pool worker's checks that the process that started it is alive.
ORPHAN_CHECK_S = 1.0


def _init_worker(parent: int) -> None:
    single_threaded()
    threading.Thread(target=_exit_when_orphaned, args=(parent,), daemon=True).start()


def _exit_when_orphaned(parent: int) -> None:
    """End this worker once its parent is gone (killed with SIGKILL, say).

    A process pool's workers otherwise outlive a killed batch and go on fitting, taking the
    CPU from the rerun that resumes the batch. A result being written when the worker ends is
    lost, never half-written (writes are atomic); the rerun fits that task again.
    """
    while os.getppid() == parent:
        time.sleep(ORPHAN_CHECK_S)
    os._exit(1)


class LocalPool(Executor):
    """A spawn-context process pool of ``jobs`` single-threaded workers.

    Parameters
    ----------
    jobs : int
        Number of worker processes (started as tasks are submitted).
    """

    kind = "local"

    def __init__(self, jobs: int):
        if int(jobs) != jobs or jobs < 1:
            raise BadInput(f"jobs={jobs}: must be a positive integer")
        self.n_workers = int(jobs)
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def _ensure_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.n_workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(os.getpid(),),
            )
        return self._pool

    def submit(self, fn: Callable, /, *args: Any) -> concurrent.futures.Future:  # noqa: D102
        pool = self._ensure_pool()
        # A spawn-context pool starts a worker inside submit() while it has fewer than
        # n_workers: the worker inherits this environment from its first instruction on.
        with _worker_environment():
            return pool.submit(fn, *args)

    def wait(self, futures: Iterable, timeout: float | None = None) -> tuple[set, set]:  # noqa: D102
        done, pending = concurrent.futures.wait(
            list(futures), timeout=timeout, return_when=concurrent.futures.FIRST_COMPLETED
        )
        return set(done), set(pending)

    def restart(self) -> None:
        """Replace a broken pool (a worker died) by a fresh one."""
        self.close(cancel=True)

    def close(self, cancel: bool = False) -> None:  # noqa: D102
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if cancel:
            # ProcessPoolExecutor cannot stop a running task; terminate its workers.
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in processes:
                with contextlib.suppress(Exception):
                    p.terminate()
            for p in processes:
                with contextlib.suppress(Exception):
                    p.join(timeout=5)
        else:
            pool.shutdown(wait=True)


def parse_scheduler(text: str) -> tuple[str, str | int]:
    """Parse ``--scheduler``: ``("local", N)`` for ``local:N``, ``("remote", ADDRESS)`` else.

    Raises
    ------
    BadInput
        For anything but ``local:N`` (N >= 1) or ``tcp://HOST:PORT`` (``tls://`` too).
    """
    if text.startswith("local:"):
        n = text[len("local:") :]
        if not n.isdigit() or int(n) < 1:
            raise BadInput(f"scheduler={text}: write local:N with N >= 1 workers, e.g. local:2")
        return "local", int(n)
    parts = urlsplit(text)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in _SCHEMES or not parts.hostname or port is None:
        raise BadInput(
            f"scheduler={text}: give a dask scheduler address tcp://HOST:PORT or local:N "
            "(a LocalCluster of N workers)"
        )
    return "remote", text


def read_scheduler_file(path: str | os.PathLike) -> str:
    """The scheduler address in a scheduler file, as ``dask scheduler --scheduler-file`` writes.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file a running dask scheduler wrote (its ``address`` key is read).

    Returns
    -------
    str
        The address, e.g. ``tcp://10.0.0.5:8786``.

    Raises
    ------
    BadInput
        One line when the file is missing, not JSON, or has no address.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise BadInput(
            f"scheduler_file={str(path)!r} does not exist; start the scheduler with "
            f"'dask scheduler --scheduler-file {path}' first"
        ) from None
    except (OSError, ValueError) as e:
        raise BadInput(f"scheduler_file={str(path)!r}: not a dask scheduler file ({e})") from None
    address = doc.get("address") if isinstance(doc, dict) else None
    if not isinstance(address, str) or not address:
        raise BadInput(f"scheduler_file={str(path)!r}: no 'address' in it; is it dask's?")
    return address


def check_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Check that something listens at a scheduler address (a TCP connection, ``timeout`` s).

    Raises
    ------
    BadInput
        One line naming the address and the reason.
    """
    parts = urlsplit(address)
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout):
            pass
    except OSError as e:
        reason = getattr(e, "strerror", None) or str(e) or type(e).__name__
        raise BadInput(
            f"cannot reach the dask scheduler at {address}: {reason} (checked for {timeout:g} s;"
            " is the scheduler running?)"
        ) from None


class DaskExecutor(Executor):
    """Tasks on a dask.distributed cluster, through a :class:`distributed.Client`.

    Parameters
    ----------
    address : str, optional
        A running scheduler (``tcp://HOST:PORT``); it is connected to at once (BadInput if
        unreachable within ``timeout`` or without workers).
    n_local : int, optional
        Instead of ``address``: start a LocalCluster of ``n_local`` single-threaded worker
        processes when the first task is submitted.
    timeout : float
        Seconds to reach the scheduler and to wait for a first worker.
    """

    kind = "dask"

    def __init__(
        self,
        address: str | None = None,
        *,
        n_local: int | None = None,
        timeout: float = CONNECT_TIMEOUT_S,
    ):
        if (address is None) == (n_local is None):
            raise ValueError("give exactly one of address and n_local")
        self._timeout = timeout
        self._cluster: LocalCluster | None = None
        self._client: Client | None = None
        self._n_local = n_local
        if address is not None:
            check_scheduler(address, timeout)
            self.address = address
            self._connect(address)
        else:
            self.address = f"local:{n_local}"
            self.n_workers = int(cast(int, n_local))  # exactly one of address, n_local is given

    def _connect(self, target: "str | LocalCluster") -> None:
        from distributed import Client

        name = target if isinstance(target, str) else self.address
        try:
            self._client = Client(target, timeout=self._timeout, set_as_default=False)
        except (OSError, TimeoutError) as e:
            reason = " ".join(str(e).split()) or type(e).__name__
            raise BadInput(f"cannot connect to the dask scheduler at {name}: {reason}") from None
        workers = self._client.scheduler_info().get("workers", {})
        if not workers:
            try:
                self._client.wait_for_workers(1, timeout=self._timeout)
            except (OSError, TimeoutError):
                self._client.close()
                raise BadInput(
                    f"the dask scheduler at {name} has no workers (waited {self._timeout:g} s);"
                    " start some with 'dask worker ADDRESS --nthreads 1'"
                ) from None
            workers = self._client.scheduler_info().get("workers", {})
        self.n_workers = max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))

    def _ensure_client(self):
        if self._client is None:
            from distributed import LocalCluster

            self._cluster = LocalCluster(
                n_workers=self._n_local,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # no dashboard (no bokeh); its HTTP server on a free port
                env=dict(WORKER_ENV),
                silence_logs=logging.ERROR,
            )
            self._connect(self._cluster)
        return self._client

    def submit(self, fn: Callable, /, *args: Any):  # noqa: D102
        return self._ensure_client().submit(fn, *args, pure=False)

    def wait(self, futures: Iterable, timeout: float | None = None) -> tuple[set, set]:  # noqa: D102
        # distributed.wait() works on the default client only; poll the futures' states instead
        # (a task lasts seconds to minutes, a poll costs microseconds).
        futures = list(futures)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            done = {f for f in futures if f.done()}
            if done or not futures or (deadline is not None and time.monotonic() >= deadline):
                return done, set(futures) - done
            time.sleep(0.05)

    def close(self, cancel: bool = False) -> None:  # noqa: D102
        client, self._client = self._client, None
        cluster, self._cluster = self._cluster, None
        if client is not None:
            with contextlib.suppress(Exception):
                if cancel:
                    client.cancel(list(client.futures.values()), force=True)
            client.close()
        if cluster is not None:
            cluster.close()


def make_executor(jobs: int | None, scheduler: str | None, n_tasks: int) -> Executor:
    """The executor that ``--jobs`` / ``--scheduler`` ask for (a remote one is connected now).

    Parameters
    ----------
    jobs : int or None
        Local pool size; None: the CPUs available, at most ``n_tasks``.
    scheduler : str or None
        ``tcp://HOST:PORT`` or ``local:N``.
    n_tasks : int
        Number of tasks (bounds the default pool size).

    Raises
    ------
    BadInput
        Both options, a bad address, an unreachable scheduler or one without workers.
    """
    if scheduler is not None:
        if jobs is not None:
            raise BadInput(
                "jobs=N is the size of the local pool; with scheduler=ADDRESS give the workers "
                "there (local:N, or the cluster's own)"
            )
        kind, value = parse_scheduler(scheduler)
        if kind == "local":
            return DaskExecutor(n_local=int(value))
        return DaskExecutor(str(value))
    if jobs is None:
        try:
            cpus = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cpus = os.cpu_count() or 1
        jobs = max(1, min(cpus, n_tasks))
    return LocalPool(jobs)
