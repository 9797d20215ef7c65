"""When each ensemble fits its surrogate, and when its kernel is final (DESIGN §6).

The surrogate of :mod:`bayesbrdf.inference.surrogate` is fitted to one ensemble's draws of the
last ``3 pilot / 4`` steps, at multiples of ``pilot``. A fit can fail: when the walkers are
still climbing towards the bulk of the posterior, their log posterior spans far more than the
fit's window (:data:`~bayesbrdf.inference.surrogate.FIT_WINDOW`), too few draws are left, and
there is no surrogate. On ``synthetic:plastic`` the Laplace starts (made without the dominance
term) sit 1700 nats below the bulk of the posterior; the walkers climb for 500-800 steps, and
with fits only at steps 100 and 200 no ensemble ever had a surrogate: the run made plain
DE + stretch steps to the end and stopped unconverged at 6000.

So an ensemble keeps fitting, at every multiple of ``pilot``, until a fit *settles*: it
succeeds, the fit a pilot earlier succeeded too, and at least :data:`SETTLED_SHARE` of the
draws it is fitted to lie inside the box of that earlier surrogate (the region where it is
finite, :mod:`bayesbrdf.inference.surrogate`): the walkers have stopped leaving the region
they were in a pilot ago. Two fits in a row are not enough: at the end of a climb both can
succeed on draws still moving, and the box of the second then misses the bulk, where every
transition is refused (measured on a Gaussian whose walkers start 40 sd away: 5 % of the
transitions accepted after two fits in a row during the climb, 100 % after a settled fit).
A failed fit keeps the surrogate the ensemble had; an ensemble stops after :data:`MAX_FITS`
fits, settled or not. When the walkers start in the bulk, the second fit (at ``2 pilot``, to
the first surrogate's transitions, which cannot leave its box) settles: fits at ``pilot`` and
``2 pilot`` only, as before this schedule.

Each fit depends on the chain so far, so the kernel is adapted; the adaptation is finite (at
most :data:`MAX_FITS` fits, at fixed steps), every kernel leaves the posterior invariant, and
the draws up to the last change of any ensemble's surrogate are burn-in
(:attr:`SurrogateSchedule.min_burn`). The chain after it is a homogeneous Markov chain with
the posterior as its invariant distribution.

A resumed run rebuilds the schedule by replaying the fits on the stored chain
(:meth:`SurrogateSchedule.replay`): a fit is a deterministic function of the draws, so the
resumed run makes the transitions the uninterrupted one made.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["FAILED", "FITTED", "MAX_FITS", "SETTLED", "SETTLED_SHARE", "SurrogateSchedule"]

#: Outcomes of a fit: no surrogate; a surrogate; a surrogate that ends the adaptation.
FAILED, FITTED, SETTLED = "failed", "fitted", "settled"
#: Share of a fit's draws inside the previous surrogate's box for the fit to settle.
SETTLED_SHARE = 0.99
#: Fits an ensemble makes at most (steps ``pilot`` to ``MAX_FITS · pilot``).
MAX_FITS = 20


@dataclass
class SurrogateSchedule:
    """Which ensembles fit a surrogate at which step, and where burn-in must end.

    Parameters
    ----------
    pilot : int
        Steps between fits (the first is at ``pilot``).
    n_ensembles : int
        Ensembles, each with its own schedule.

    Attributes
    ----------
    fits : list of list of (int, str)
        Per ensemble, the ``(step, outcome)`` of every fit made (:data:`FAILED`,
        :data:`FITTED` or :data:`SETTLED`).
    """

    pilot: int
    n_ensembles: int
    fits: list[list[tuple[int, str]]] = field(init=False)

    def __post_init__(self) -> None:
        self.fits = [[] for _ in range(self.n_ensembles)]

    def adapting(self, k: int) -> bool:
        """Whether ensemble ``k`` still fits surrogates."""
        made = self.fits[k]
        return len(made) < MAX_FITS and not (made and made[-1][1] == SETTLED)

    def may_settle(self, k: int) -> bool:
        """Whether ensemble ``k``'s next fit may settle: its last one (a pilot ago) succeeded."""
        return bool(self.fits[k]) and self.fits[k][-1][1] != FAILED

    def due(self, step: int) -> list[int]:
        """The ensembles that fit a surrogate at ``step``."""
        if step <= 0 or step % self.pilot:
            return []
        return [k for k in range(self.n_ensembles) if self.adapting(k)]

    def next_fit(self, done: int) -> int | None:
        """The first step after ``done`` at which an ensemble fits; None when none will."""
        if not any(self.adapting(k) for k in range(self.n_ensembles)):
            return None
        return (done // self.pilot + 1) * self.pilot

    def record(self, k: int, step: int, outcome: str) -> None:
        """Note the outcome of ensemble ``k``'s fit at ``step``."""
        if outcome not in (FAILED, FITTED, SETTLED):
            raise ValueError(f"unknown fit outcome {outcome!r}")
        self.fits[k].append((int(step), outcome))

    @property
    def min_burn(self) -> int:
        """The last step at which any ensemble's surrogate changed (0 if none did)."""
        return max((s for made in self.fits for s, o in made if o != FAILED), default=0)

    def replay(self, done: int, fit: Callable[[int, int], str]) -> None:
        """Make the fits of steps up to ``done`` again: ``fit(k, step)`` gives each outcome."""
        step = self.pilot
        while step <= done:
            for k in self.due(step):
                self.record(k, step, fit(k, step))
            step += self.pilot
