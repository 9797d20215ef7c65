"""When each ensemble fits its surrogate, which fit it uses, and when that is final (DESIGN §6).

The surrogate of :mod:`bayesbrdf.inference.surrogate` is fitted to one ensemble's draws of the
last ``3 pilot / 4`` steps, at multiples of ``pilot``. Proposals of a surrogate transition stay
inside the surrogate's box (the pilot draws' range, widened), so a surrogate fitted while the
walkers are still moving towards the bulk of the posterior holds them back: only the plain
steps can leave its box. And a fit can fail: when the walkers are climbing, their log
posterior spans more than the fit's window
(:data:`~bayesbrdf.inference.surrogate.FIT_WINDOW`) and too few draws are left.

So an ensemble fits at every multiple of ``pilot`` until a fit *settles*: it succeeds, the fit
a pilot earlier succeeded too, and at least :data:`SETTLED_SHARE` of the draws it is fitted to
lie inside the box of that earlier fit (the walkers have stopped leaving the region they were
in a pilot ago). A settled fit is used for the rest of the run. Before one settles, the
ensemble uses its first fit (at ``pilot``) while its walkers stay in that fit's box, and plain
steps otherwise: a fit that fails or does not settle leaves the ensemble with plain steps,
which climb fastest. An ensemble stops fitting after :data:`MAX_FITS` fits. When the walkers
start in the bulk, the fit at ``2 pilot`` (to the first surrogate's transitions) settles: fits
at ``pilot`` and ``2 pilot``, both used.

Measured on a Gaussian in 3 dimensions (sd 0.01) whose walkers start 40 sd from the mode
(2 ensembles of 8 walkers, pilot 30, seeds 3-5): with fits at ``pilot`` and ``2 pilot`` only
(the rule before this module), 4 of the 6 ensembles never had a surrogate; with this schedule
every ensemble settles within five fits (by step 150) and accepts all of its transitions. On
``synthetic:metal-diffraction`` 98.9-100 % of the draws of the fit at ``2 pilot`` lie in the
first fit's box, so the threshold of 90 % leaves such runs as they were.

A fit the ensemble would use (its first, or a settled one) is tried first: from the walkers'
state at the fit, :data:`TRIAL_TRANSITIONS` transitions are proposed for every walker and
scored by their mean acceptance probability (nothing is accepted; the proposals come from a
generator seeded by the run's seed, the ensemble and the step, and do not touch the sampler's).
Below :data:`MIN_TRIAL_ACCEPTANCE` the fit is :data:`POOR`: not used, and the ensemble keeps
fitting. The threshold is where transitions stop paying: a step is a transition with
probability 0.8 (:data:`~bayesbrdf.inference.moves.TRANSITION_WEIGHT`), an accepted one is
worth about τ ≈ 30 plain steps (a nearly independent draw), so a kernel whose transitions
accept ``a`` advances about ``0.2 + 0.8 · 30 · a`` plain steps' worth per step, less than plain
steps alone for ``a`` below 0.03, before the cost of the inner chains. On 19 MERL
reconstructions (results/nbrdf_convergence.csv at bd1d675), every fit that did not converge in
6000 steps had an ensemble whose settled surrogate accepted under 21 % of its transitions, 8 of
10 under 1 %.

A settled fit in use is tried again at every later multiple of ``pilot`` (the same trial, from
the walkers' state then): the walkers can move on to where the quadratic no longer holds. On
nbrdf:beige-fabric an ensemble's fit settled at step 200 with a trial of 0.27, and its
transitions then accepted 0.7 % of the time over 6000 steps (the surrogate's error over the kept
draws had an sd of 708 nats). A failed trial drops the fit (:data:`DROPPED`): plain steps, and
the ensemble fits again, within :data:`MAX_FITS` fits and drops.

Each fit depends on the chain so far, so the kernel is adapted; the adaptation is finite (at
most :data:`MAX_FITS` fits, at fixed steps), every kernel leaves the posterior invariant, and
the draws up to the last change of any ensemble's kernel (a drop included) are burn-in
(:attr:`SurrogateSchedule.min_burn`). After it the chain is a homogeneous Markov chain with
the posterior as its invariant distribution.

An ensemble found stuck where the posterior has no mass (:mod:`bayesbrdf.inference.restarts`)
is started again: :data:`RESTARTED` is recorded, its walkers are redrawn, and its adaptation
starts afresh as at the start of the run (its next fit is a first fit, and it has
:data:`MAX_FITS` fits again). The restart is a change of kernel for the burn-in. So is the
reset of an ensemble's stray walkers (:meth:`SurrogateSchedule.record_reset`), which leaves
its adaptation as it is.

A resumed run rebuilds the schedule by replaying the fits on the stored chain
(:meth:`SurrogateSchedule.replay`): a fit is a deterministic function of the draws, so the
resumed run makes the transitions the uninterrupted one made.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = [
    "DROPPED",
    "FAILED",
    "FITTED",
    "MAX_FITS",
    "MIN_TRIAL_ACCEPTANCE",
    "OUTCOMES",
    "POOR",
    "RESTARTED",
    "SETTLED",
    "SETTLED_SHARE",
    "TRIAL_TRANSITIONS",
    "SurrogateSchedule",
]

#: Outcomes of a fit: no surrogate; a surrogate; a surrogate that ends the adaptation; a
#: surrogate that would be used but failed its trial (not used, and the adaptation goes on); a
#: settled surrogate that failed a later trial (dropped, and the adaptation goes on); an
#: ensemble started again (its walkers redrawn, the adaptation afresh).
FAILED, FITTED, SETTLED, POOR, DROPPED = "failed", "fitted", "settled", "poor", "dropped"
RESTARTED = "restarted"
OUTCOMES = (FAILED, FITTED, SETTLED, POOR, DROPPED, RESTARTED)
#: Mean acceptance probability of the trial transitions below which a fit is :data:`POOR`.
MIN_TRIAL_ACCEPTANCE = 0.05
#: Transitions per walker in a fit's trial.
TRIAL_TRANSITIONS = 4
#: Share of a fit's draws inside the previous fit's box for the fit to settle.
SETTLED_SHARE = 0.9
#: Fits an ensemble makes at most (steps ``pilot`` to ``MAX_FITS · pilot``).
MAX_FITS = 20


@dataclass
class SurrogateSchedule:
    """Which ensembles fit a surrogate at which step, which fits they use, and the burn-in.

    Parameters
    ----------
    pilot : int
        Steps between fits (the first is at ``pilot``).
    n_ensembles : int
        Ensembles, each with its own schedule.

    Attributes
    ----------
    fits : list of list of (int, str)
        Per ensemble, the ``(step, outcome)`` of every fit made, every drop and every restart
        (one of :data:`OUTCOMES`).
    resets : list of list of (int, list of int)
        Per ensemble, the ``(step, walkers)`` of every reset of stray walkers.

    Examples
    --------
    >>> s = SurrogateSchedule(100, 1)
    >>> s.record(0, 100, FAILED); s.record(0, 200, FITTED); s.record(0, 300, SETTLED)
    >>> [s.uses(0, i) for i in range(3)], s.min_burn, s.adapting(0), s.due(400)
    ([False, False, True], 300, False, [0])
    """

    pilot: int
    n_ensembles: int
    fits: list[list[tuple[int, str]]] = field(init=False)
    resets: list[list[tuple[int, list[int]]]] = field(init=False)

    def __post_init__(self) -> None:
        self.fits = [[] for _ in range(self.n_ensembles)]
        self.resets = [[] for _ in range(self.n_ensembles)]

    def adapting(self, k: int) -> bool:
        """Whether ensemble ``k`` still fits surrogates."""
        made = self._current(k)
        return len(made) < MAX_FITS and not (made and made[-1][1] == SETTLED)

    def monitoring(self, k: int) -> bool:
        """Whether ensemble ``k`` samples with a settled fit (tried again at every pilot)."""
        made = self._current(k)
        return bool(made) and made[-1][1] == SETTLED

    def may_settle(self, k: int) -> bool:
        """Whether ensemble ``k``'s next fit may settle: its last one (a pilot ago) succeeded.

        A :data:`POOR` fit succeeded: its box says where the walkers were.
        """
        made = self._current(k)
        return bool(made) and made[-1][1] != FAILED

    def would_use(self, k: int, outcome: str) -> bool:
        """Whether ensemble ``k`` would sample with a fit of ``outcome`` made next."""
        return outcome == SETTLED or (outcome == FITTED and not self._current(k))

    def uses(self, k: int, i: int = -1) -> bool:
        """Whether ensemble ``k`` samples with its ``i``-th fit (the first, or a settled one).

        The first fit after a restart counts as a first fit.
        """
        made = self.fits[k]
        i = i % len(made)
        first = i == 0 or made[i - 1][1] == RESTARTED
        return made[i][1] == SETTLED or (first and made[i][1] == FITTED)

    def restarts(self, k: int) -> int:
        """How often ensemble ``k`` has been started again."""
        return sum(outcome == RESTARTED for _, outcome in self.fits[k])

    def last_restart(self, k: int) -> int:
        """The step of ensemble ``k``'s last restart (0 if none)."""
        return max((s for s, outcome in self.fits[k] if outcome == RESTARTED), default=0)

    def last_move(self, k: int) -> int:
        """The step at which ensemble ``k``'s walkers were last moved: restart or reset."""
        return max([self.last_restart(k)] + [s for s, _ in self.resets[k]])

    def due(self, step: int) -> list[int]:
        """The ensembles that fit a surrogate, or try their settled one again, at ``step``."""
        if step <= 0 or step % self.pilot:
            return []
        return [k for k in range(self.n_ensembles) if self._due(k)]

    def next_fit(self, done: int) -> int | None:
        """The first step after ``done`` at which an ensemble is due; None when none will be."""
        if not any(self._due(k) for k in range(self.n_ensembles)):
            return None
        return (done // self.pilot + 1) * self.pilot

    def _due(self, k: int) -> bool:
        return self.adapting(k) or self.monitoring(k)

    def _current(self, k: int) -> list[tuple[int, str]]:
        """Ensemble ``k``'s fits since its last restart (all of them if none)."""
        made = self.fits[k]
        since = [i for i, (_, outcome) in enumerate(made) if outcome == RESTARTED]
        return made[since[-1] + 1 :] if since else made

    def record(self, k: int, step: int, outcome: str) -> None:
        """Note the outcome of ensemble ``k``'s fit, or the drop of its surrogate, at ``step``."""
        if outcome not in OUTCOMES:
            raise ValueError(f"unknown fit outcome {outcome!r}")
        self.fits[k].append((int(step), outcome))

    def record_reset(self, k: int, step: int, walkers) -> None:
        """Note that ensemble ``k``'s stray ``walkers`` were moved at ``step``."""
        self.resets[k].append((int(step), [int(w) for w in walkers]))

    @property
    def min_burn(self) -> int:
        """The last step at which an ensemble's kernel changed (0 if none did).

        A kernel changes at a fit it uses, at the first fit it does not use (or a drop) after
        one it did (back to plain steps), at a restart and at a reset of strays.
        """
        changed = [
            step
            for k, made in enumerate(self.fits)
            for i, (step, outcome) in enumerate(made)
            if outcome == RESTARTED or self.uses(k, i) or (i > 0 and self.uses(k, i - 1))
        ]
        changed += [step for made in self.resets for step, _ in made]
        return max(changed, default=0)

    def replay(
        self,
        done: int,
        fit: Callable[[int, int], object],
        restart: Callable[[int], object] | None = None,
    ) -> None:
        """Make the fits, trials and restarts of steps up to ``done`` again.

        ``fit(k, step)`` each fit due, then ``restart(step)`` at every multiple of ``pilot``.
        """
        step = self.pilot
        while step <= done:
            for k in self.due(step):
                fit(k, step)
            if restart is not None:
                restart(step)
            step += self.pilot
