"""The surrogate fit schedule (bayesbrdf.inference.schedule) against its rules."""

import pytest

from bayesbrdf.inference.schedule import (
    DROPPED,
    FAILED,
    FITTED,
    MAX_FITS,
    POOR,
    RESTARTED,
    SETTLED,
    SurrogateSchedule,
)


def _run(outcomes: dict[int, list[str]], pilot: int = 10, n: int = 2, until: int = 1000):
    """Drive a schedule with the fit outcomes per ensemble, in order (then FAILED).

    An ensemble with a settled fit passes its trials until its next outcome is DROPPED.
    """
    schedule = SurrogateSchedule(pilot, n)
    left = {k: list(v) for k, v in outcomes.items()}

    def fit(k, step):
        if schedule.monitoring(k):
            if left[k] and left[k][0] == DROPPED:
                schedule.record(k, step, left[k].pop(0))
            return
        schedule.record(k, step, left[k].pop(0) if left[k] else FAILED)

    schedule.replay(until, fit)
    return schedule


def test_a_settled_second_fit_ends_the_adaptation_at_two_pilots():
    s = _run({0: [FITTED, SETTLED], 1: [FITTED, SETTLED]})
    assert s.fits == [[(10, FITTED), (20, SETTLED)], [(10, FITTED), (20, SETTLED)]]
    assert s.min_burn == 20 and not s.adapting(0) and not s.adapting(1)
    assert s.due(30) == [0, 1]  # the trials of the settled fits


def test_fits_go_on_until_one_settles_and_burn_in_follows_the_last_change():
    s = _run({0: [FAILED, FITTED, FITTED, FAILED, FITTED, SETTLED], 1: [FITTED, SETTLED]})
    assert [o for _, o in s.fits[0]] == [FAILED, FITTED, FITTED, FAILED, FITTED, SETTLED]
    assert [step for step, _ in s.fits[0]] == [10, 20, 30, 40, 50, 60]
    assert [s.uses(0, i) for i in range(6)] == [False] * 5 + [True]  # only the settled one
    assert s.min_burn == 60 and not (s.adapting(0) or s.adapting(1))


def test_the_first_fit_is_used_until_a_later_one_does_not_settle():
    s = _run({0: [FITTED, FITTED, FITTED, SETTLED], 1: [FAILED, FAILED, FITTED, SETTLED]})
    assert [s.uses(0, i) for i in range(4)] == [True, False, False, True]
    assert [s.uses(1, i) for i in range(4)] == [False, False, False, True]
    # ensemble 0 changed at 10 (first fit), 20 (back to plain steps) and 40 (settled)
    assert s.min_burn == 40
    early = _run({0: [FITTED, FITTED], 1: [FITTED, SETTLED]}, until=20)
    assert early.min_burn == 20 and early.adapting(0) and not early.adapting(1)


def test_only_a_fit_after_a_successful_one_may_settle():
    s = SurrogateSchedule(10, 1)
    assert not s.may_settle(0)
    s.record(0, 10, FAILED)
    assert not s.may_settle(0)
    s.record(0, 20, FITTED)
    assert s.may_settle(0)
    with pytest.raises(ValueError, match="unknown fit outcome"):
        s.record(0, 30, "maybe")


def test_an_ensemble_that_never_settles_stops_after_max_fits():
    s = _run({0: [FAILED] * 3 + [FITTED] * 100, 1: [FITTED, SETTLED]})
    assert len(s.fits[0]) == MAX_FITS and s.fits[0][-1] == (10 * MAX_FITS, FITTED)
    assert not any(s.uses(0, i) for i in range(MAX_FITS))
    never = _run({0: [FAILED] * 100, 1: [FITTED, SETTLED]})
    assert s.min_burn == never.min_burn == 20  # ensemble 0's kernel never changed


def test_fits_fall_on_multiples_of_pilot_only():
    s = SurrogateSchedule(25, 3)
    assert s.due(0) == [] and s.due(30) == [] and s.due(50) == [0, 1, 2]
    assert s.next_fit(0) == 25 and s.next_fit(25) == 50 and s.next_fit(49) == 50


@pytest.mark.parametrize("until", [9, 10, 35])
def test_replay_makes_exactly_the_fits_up_to_its_step(until):
    s = _run({0: [], 1: []}, until=until)
    assert [step for step, _ in s.fits[0]] == list(range(10, until + 1, 10))


def test_a_poor_fit_is_not_used_and_the_ensemble_keeps_fitting():
    s = SurrogateSchedule(10, 1)
    assert s.would_use(0, FITTED) and s.would_use(0, SETTLED) and not s.would_use(0, FAILED)
    s.record(0, 10, POOR)  # the first fit, failed its trial
    assert not s.uses(0) and s.adapting(0) and s.may_settle(0)  # its box still counts
    assert not s.would_use(0, FITTED) and s.would_use(0, SETTLED)
    s.record(0, 20, POOR)  # a settling fit that failed its trial
    assert not s.uses(0) and s.adapting(0) and s.min_burn == 0  # plain steps throughout
    s.record(0, 30, SETTLED)
    assert s.uses(0) and not s.adapting(0) and s.min_burn == 30
    used_first = _run({0: [FITTED, POOR, FITTED, SETTLED]}, n=1)
    assert used_first.min_burn == 40  # back to plain steps at 20, settled at 40
    assert [used_first.uses(0, i) for i in range(4)] == [True, False, False, True]


def test_a_settled_fit_is_tried_at_every_pilot_and_a_failed_trial_restarts_the_fitting():
    s = SurrogateSchedule(10, 1)
    s.record(0, 10, FITTED)
    s.record(0, 20, SETTLED)
    assert not s.adapting(0) and s.monitoring(0) and s.due(30) == [0] and s.next_fit(20) == 30
    s.record(0, 50, DROPPED)  # trials at 30 and 40 passed
    assert not s.uses(0) and s.adapting(0) and not s.monitoring(0) and s.min_burn == 50
    assert s.may_settle(0)  # the dropped fit's box says where the walkers were
    s.record(0, 60, FITTED)
    s.record(0, 70, SETTLED)
    assert s.uses(0) and s.min_burn == 70
    dropped = _run({0: [FITTED, SETTLED, DROPPED, SETTLED]}, n=1)
    assert dropped.fits[0] == [(10, FITTED), (20, SETTLED), (30, DROPPED), (40, SETTLED)]
    assert dropped.min_burn == 40
    last = _run({0: [FAILED] * (MAX_FITS - 2) + [SETTLED, DROPPED]}, n=1)
    assert len(last.fits[0]) == MAX_FITS and last.next_fit(10 * MAX_FITS) is None  # plain steps


def test_a_restart_starts_the_adaptation_afresh_and_ends_the_burn_in_no_earlier():
    s = _run({0: [FITTED, SETTLED], 1: [FITTED, SETTLED]}, until=40)
    assert s.monitoring(1) and not s.adapting(1)
    s.record(1, 50, RESTARTED)
    assert s.restarts(1) == 1 and s.last_restart(1) == 50 and s.restarts(0) == 0
    assert s.adapting(1) and not s.monitoring(1) and not s.may_settle(1)  # no box to settle in
    assert s.min_burn == 50 and s.due(60) == [0, 1]
    assert s.would_use(1, FITTED)  # its first fit after the restart is a first fit
    s.record(1, 60, FITTED)
    assert s.uses(1) and s.may_settle(1) and s.min_burn == 60
    s.record(1, 70, SETTLED)
    assert s.monitoring(1) and s.min_burn == 70
    # MAX_FITS counts from the restart: a full set of fits again
    s.record(0, 80, RESTARTED)
    for step in range(90, 90 + 10 * (MAX_FITS - 1), 10):
        s.record(0, step, FAILED)
    assert s.adapting(0)
    s.record(0, 90 + 10 * (MAX_FITS - 1), FAILED)
    assert not s.adapting(0) and s.last_restart(0) == 80


def test_a_restart_without_a_fit_in_use_still_changes_the_kernel():
    s = SurrogateSchedule(10, 1)
    s.record(0, 10, FAILED)
    s.record(0, 20, RESTARTED)
    assert s.min_burn == 20 and s.adapting(0)


def test_replay_makes_the_restart_checks_at_every_pilot_after_the_fits():
    calls = []
    s = SurrogateSchedule(10, 1)
    s.replay(35, lambda k, step: calls.append(("fit", k, step)), lambda step: calls.append(step))
    assert calls == [("fit", 0, 10), 10, ("fit", 0, 20), 20, ("fit", 0, 30), 30]
