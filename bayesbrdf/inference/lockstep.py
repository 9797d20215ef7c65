"""Step several emcee ensembles together, so that one log-posterior call serves them all.

emcee's red-blue moves call ``log_prob`` with half of one ensemble's walkers at a time, so K
ensembles run one after another make 2K calls of W/2 walkers per step. :class:`Lockstep` runs
each ensemble's chunk in its own thread and routes its calls through :meth:`Lockstep.client`:
a call waits until every running ensemble has made its own, then the last one to arrive
evaluates all their walkers in one call and hands each ensemble its rows. The threads only take
turns (one evaluates, the others wait), and a walker's log posterior does not depend on which
walkers share its call (the plan sums per walker), so every chain is bitwise the one its
ensemble gives alone; what changes is that each call is K times larger, which the plan's
threads and the fixed cost per call (priors, transforms, dispatch) turn into speed.
"""

import threading
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["Lockstep"]


class _Stopped(Exception):
    """Raised in a job whose partner stopped (an exception, or Ctrl-C in the caller)."""


class Lockstep:
    """Batch the log-posterior calls of jobs that run at the same time (module docstring).

    Parameters
    ----------
    log_prob : callable
        Vectorised ``(W, P) -> (W,)``.
    """

    def __init__(self, log_prob: Callable[[np.ndarray], np.ndarray]):
        self._log_prob = log_prob
        self._cond = threading.Condition()
        self._running = 0
        self._asked: dict[int, np.ndarray] = {}
        self._answers: dict[int, np.ndarray | BaseException] = {}
        self._stop = False

    def client(self, key: int) -> Callable[[np.ndarray], np.ndarray]:
        """The ``log_prob`` for job ``key``: its calls are evaluated with the other jobs'."""

        def log_prob(z: np.ndarray) -> np.ndarray:
            return self._call(key, z)

        return log_prob

    def run(self, jobs: Mapping[int, Callable[[], None]]) -> None:
        """Run every ``jobs[key]()`` at once, job ``key`` calling through :meth:`client`.

        A single job runs in the calling thread. When a job raises, the others stop at their
        next call, and once all have stopped the exception is raised here (that of the lowest
        key when several jobs raised; an exception of a shared ``log_prob`` call goes to the
        lowest key that asked).
        """
        self._running, self._stop = len(jobs), False
        if len(jobs) == 1:
            (job,) = jobs.values()
            try:
                job()
            finally:
                self._running = 0
            return
        errors: dict[int, BaseException] = {}

        def target(key: int, job: Callable[[], None]) -> None:
            try:
                job()
            except _Stopped:
                pass
            except BaseException as e:  # noqa: BLE001 (handed to the calling thread)
                errors[key] = e
                with self._cond:
                    self._stop = True
                    self._cond.notify_all()
            finally:
                self._leave()

        threads = [
            threading.Thread(target=target, args=(k, j), daemon=True, name=f"ensemble-{k}")
            for k, j in jobs.items()
        ]
        for t in threads:
            t.start()
        try:
            for t in threads:
                t.join()
        except BaseException:  # Ctrl-C: the jobs stop at their next call
            with self._cond:
                self._stop = True
                self._cond.notify_all()
            for t in threads:
                t.join()
            raise
        if errors:
            raise errors[min(errors)]

    def _call(self, key: int, z: np.ndarray) -> np.ndarray:
        if self._stop:
            raise _Stopped
        if self._running <= 1:
            return self._log_prob(z)
        with self._cond:
            self._asked[key] = z
            self._evaluate_when_all_asked()
            while key not in self._answers and not self._stop:
                self._cond.wait()
            answer = self._answers.pop(key, None)
        if answer is None:
            raise _Stopped
        if isinstance(answer, BaseException):
            raise answer
        return answer

    def _leave(self) -> None:
        with self._cond:
            self._running -= 1
            self._evaluate_when_all_asked()
            self._cond.notify_all()

    def _evaluate_when_all_asked(self) -> None:
        """With the lock held: once every running job has asked, answer all of them."""
        if self._stop or not self._asked or len(self._asked) < self._running:
            return
        asked, self._asked = self._asked, {}
        keys = sorted(asked)
        try:
            values = np.asarray(self._log_prob(np.concatenate([asked[k] for k in keys])))
            bounds = np.cumsum([len(asked[k]) for k in keys])[:-1]
            for k, part in zip(keys, np.split(values, bounds), strict=True):
                self._answers[k] = part
        except BaseException as e:  # noqa: BLE001 (raised by the first job that asked)
            self._answers[keys[0]] = e
            self._stop = True
        self._cond.notify_all()
