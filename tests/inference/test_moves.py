"""Surrogate transitions leave the target invariant for every sequence of inner move types."""

import numpy as np
import pytest

from bayesbrdf.inference.moves import INNER_STEPS, emcee_moves

MU, SD = 1.5, 0.4  # the target, N(MU, SD²) in one dimension
N = 1_000_000  # walkers moved at once: independent given the fixed complement


def log_target(z: np.ndarray) -> np.ndarray:
    return -0.5 * ((z[:, 0] - MU) / SD) ** 2


def poor_surrogate(z: np.ndarray) -> np.ndarray:
    """Wrong centre and far too wide: the inner chains end far from the target's distribution."""
    return -0.5 * ((z[:, 0] - 0.9) / 3.0) ** 2


def _transition(kinds: str, seed: int) -> np.ndarray:
    """One surrogate transition of N walkers drawn from the target, as the move makes it."""
    move = emcee_moves("surrogate")[0][0]
    move.surrogate = poor_surrogate
    by_kind = {"D": move.plain[0][0], "S": move.plain[1][0]}
    random = np.random.RandomState(seed)
    complement = MU + SD * np.random.RandomState(0).randn(2, 1)  # two walkers: a strong test
    for m, _ in move.plain:
        m.setup(complement)
    x = MU + SD * random.randn(N, 1)
    s_x = poor_surrogate(x)
    first_half = [by_kind[k] for k in kinds] if kinds else None
    y, s_y = move._inner_chain(x, s_x, [complement], random, first_half=first_half)
    log_ratio = (log_target(y) - log_target(x)) - (s_y - s_x)
    take = log_ratio > np.log(random.rand(N))
    return np.where(take[:, None], y, x)[:, 0]


@pytest.mark.parametrize("kinds", ["DS", "SD", "DD", "S", ""], ids=lambda k: k or "drawn")
def test_a_transition_keeps_the_target_whatever_the_move_types(kinds):
    """x ~ target in, y ~ target out (stationarity), within 4 Monte Carlo standard errors.

    Without the palindrome (the inner types run once: DE then stretch, or stretch then DE) the
    same check moves the mean by +32 and -32 standard errors and the variance by -13 and +11:
    a composite kernel is reversible only when its sequence reads the same backwards.
    """
    y = _transition(kinds, seed=11)
    assert abs(y.mean() - MU) < 4 * SD / np.sqrt(N)
    assert abs(y.var() - SD**2) < 4 * SD**2 * np.sqrt(2.0 / N)


def test_inner_chains_are_palindromes_of_the_drawn_types():
    move = emcee_moves("surrogate")[0][0]
    calls = []

    class Recorder:
        def __init__(self, name):
            self.name = name

        def get_proposal(self, x, rest, random):
            calls.append(self.name)
            return x.copy(), np.zeros(len(x))

    move.surrogate = poor_surrogate
    move.plain = [(Recorder("D"), 0.8), (Recorder("S"), 0.2)]
    x = np.zeros((3, 1))
    move._inner_chain(x, poor_surrogate(x), [x], np.random.RandomState(0))
    assert len(calls) == INNER_STEPS and calls == calls[::-1]
    assert set(calls) == {"D", "S"}


def test_trial_acceptance_estimates_the_acceptance_of_real_transitions():
    """The trial's mean acceptance probability against the share of real transitions accepted
    from the same state (emcee's own propose, repeated), for a good and a poor surrogate."""
    import emcee

    x = MU + SD * np.random.RandomState(1).randn(64, 1)
    lp = log_target(x)
    for surrogate, low, high in ((log_target, 1.0, 1.0), (poor_surrogate, 0.02, 0.6)):
        move = emcee_moves("surrogate")[0][0]
        move.surrogate = surrogate
        trial = move.trial_acceptance(x, lp, log_target, np.random.RandomState(2), n_trials=50)
        again = move.trial_acceptance(x, lp, log_target, np.random.RandomState(2), n_trials=50)
        assert trial == again and move.n_proposed == 0  # deterministic, and nothing counted
        assert low <= trial <= high
        model = emcee.model.Model(
            log_target, lambda y: (log_target(y), None), map, np.random.RandomState(3)
        )
        for _ in range(200):
            move.propose(model, emcee.State(x.copy(), log_prob=lp.copy()))
        counted = move.n_accepted / move.n_proposed
        assert abs(trial - counted) < 4 * np.sqrt(trial * (1 - trial) / move.n_proposed) + 0.02
