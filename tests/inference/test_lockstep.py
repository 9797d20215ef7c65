"""Lockstep: jobs running at once share their log-posterior calls, and stop together."""

import threading

import numpy as np
import pytest

from bayesbrdf.inference.lockstep import Lockstep


def _run_with_timeout(lockstep: Lockstep, jobs: dict, timeout: float = 30.0) -> None:
    """``lockstep.run(jobs)``, failing the test instead of hanging if it deadlocks."""
    outcome: dict = {}

    def target():
        try:
            lockstep.run(jobs)
        except BaseException as e:  # noqa: BLE001 (re-raised below)
            outcome["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "Lockstep.run deadlocked"
    if "error" in outcome:
        raise outcome["error"]


def test_calls_of_running_jobs_are_evaluated_together_and_answered_row_by_row():
    seen = []

    def log_prob(z):
        seen.append(z[:, 0].copy())
        return 10.0 * z[:, 0]

    lockstep = Lockstep(log_prob)
    got = {}

    def job(key, n_calls, rows):
        f = lockstep.client(key)

        def run():
            got[key] = [f(np.full((rows, 2), float(key + 10 * i))) for i in range(n_calls)]

        return run

    # Job 1 makes fewer calls: after it finishes, job 0's calls go alone.
    _run_with_timeout(lockstep, {0: job(0, 3, 2), 1: job(1, 1, 3)})
    assert [s.tolist() for s in seen] == [[0, 0, 1, 1, 1], [10, 10], [20, 20]]
    assert [a.tolist() for a in got[0]] == [[0, 0], [100, 100], [200, 200]]
    assert [a.tolist() for a in got[1]] == [[10, 10, 10]]


def test_an_error_outside_log_prob_stops_the_partner_waiting_in_a_call():
    lockstep = Lockstep(lambda z: z[:, 0])
    calls = []

    def waiting():
        calls.append(lockstep.client(0)(np.zeros((2, 1))))  # its partner never asks

    def failing():
        raise ValueError("move failed")

    with pytest.raises(ValueError, match="move failed"):
        _run_with_timeout(lockstep, {0: waiting, 1: failing})
    assert calls == []


def test_an_error_in_a_shared_call_is_raised_once_and_every_job_stops():
    def log_prob(z):
        raise FloatingPointError("bad walker")

    lockstep = Lockstep(log_prob)
    after = []

    def job(key):
        def run():
            lockstep.client(key)(np.zeros((1, 1)))
            after.append(key)

        return run

    with pytest.raises(FloatingPointError, match="bad walker"):
        _run_with_timeout(lockstep, {0: job(0), 1: job(1), 2: job(2)})
    assert after == []


def test_a_single_job_calls_log_prob_directly_in_the_calling_thread():
    threads = []

    def log_prob(z):
        threads.append(threading.current_thread())
        return z[:, 0]

    lockstep = Lockstep(log_prob)
    lockstep.run({5: lambda: lockstep.client(5)(np.ones((4, 1)))})
    assert threads == [threading.current_thread()]
