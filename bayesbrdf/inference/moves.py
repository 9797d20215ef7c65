"""The emcee moves of the sampler (DESIGN §6): the DE + stretch mixture, and its surrogate form.

``"de-stretch"`` is emcee's ``DEMove`` (weight 0.8) and ``StretchMove`` (0.2). A fit's default
(``moves="auto"``, :func:`bayesbrdf.fitting.resolve_moves`) takes ``"surrogate"`` for runs of
more than 200 steps and ``"de-stretch"`` for shorter ones.
Both are random walks: on the 12-parameter BRDF posteriors their autocorrelation time is
~25-35 steps, near the limit of any random-walk proposal in 12 dimensions.

``"surrogate"`` is the surrogate transition method (J. S. Liu, *Monte Carlo Strategies in
Scientific Computing*, 2001, §9.4.3; also known as delayed acceptance): a walker x proposes y
by running :data:`INNER_STEPS` steps of the same DE + stretch mixture on a cheap surrogate
``s`` of the log posterior (:mod:`bayesbrdf.inference.surrogate`), with the complementary
half-ensemble held fixed, and y is accepted with probability

    min(1, exp([log p(y) - log p(x)] - [s(y) - s(x)])).

Each inner step is a DE or a stretch move (drawn with the weights of :data:`MOVES`, one type
for the whole half-ensemble), reversible with respect to ``exp(s)``. A composition of
reversible kernels is reversible only if it reads the same backwards, so the inner chain
draws the types of its first ``INNER_STEPS / 2`` steps and runs them, then runs them again in
reverse order: the sequence is a palindrome, the inner chain is reversible with respect to
``exp(s)`` for every sequence drawn, and the transition is an exact Metropolis-Hastings step
for p whatever s is, for each sequence and not only on average over them. A good s makes y a
nearly independent draw that is accepted almost always, for one evaluation of p per walker and
step, as before. Of the steps,
:data:`TRANSITION_WEIGHT` are such transitions; the rest are plain DE + stretch steps, which
keep the chain irreducible where s is ``-inf`` (outside the box it was fitted in) and carry
the pilot phase, before a surrogate exists.
"""

import numpy as np

__all__ = [
    "DEFAULT_PILOT",
    "INNER_STEPS",
    "MOVE_SETS",
    "MOVES",
    "TRANSITION_WEIGHT",
    "emcee_moves",
]

#: The emcee move mixture, as (name, weight).
MOVES = (("DEMove", 0.8), ("StretchMove", 0.2))
#: The move sets :func:`emcee_moves` builds.
MOVE_SETS = ("de-stretch", "surrogate")
#: Share of the steps that are surrogate transitions, once the surrogate is fitted.
TRANSITION_WEIGHT = 0.8
#: DE + stretch steps on the surrogate per transition (even: a palindrome of move types).
INNER_STEPS = 40
#: Plain steps before the surrogate is fitted to their last three quarters.
DEFAULT_PILOT = 100


def emcee_moves(moves: str) -> list:
    """The ``moves`` argument of ``emcee.EnsembleSampler`` for a set of :data:`MOVE_SETS`.

    For ``"surrogate"`` it is one :class:`SurrogateTransitionMove` (weight 1) that makes
    plain steps until its ``surrogate`` attribute is set.
    """
    import emcee

    if moves not in MOVE_SETS:
        raise ValueError(f"unknown move set {moves!r}; valid: {', '.join(MOVE_SETS)}")
    kinds = {"DEMove": emcee.moves.DEMove, "StretchMove": emcee.moves.StretchMove}
    plain = [(kinds[name](), weight) for name, weight in MOVES]
    if moves == "de-stretch":
        return plain
    return [(_transition_class()(plain), 1.0)]


def _transition_class():
    """The move class (built on first use: emcee is imported only by the commands)."""
    import emcee

    class SurrogateTransitionMove(emcee.moves.RedBlueMove):
        """Surrogate transitions mixed with plain moves (module docstring).

        Attributes
        ----------
        surrogate : callable or None
            ``(n, P) -> (n,)``; None makes every step a plain one.
        n_proposed, n_accepted : int
            Walker proposals made and accepted by transitions.
        """

        def __init__(self, plain: list) -> None:
            super().__init__()
            self.plain = plain
            self.surrogate = None
            self.n_proposed = 0
            self.n_accepted = 0

        def _plain_move(self, random):
            u = random.rand()
            for move, weight in self.plain[:-1]:
                if u < weight:
                    return move
                u -= weight
            return self.plain[-1][0]

        def propose(self, model, state):
            if self.surrogate is None or model.random.rand() >= TRANSITION_WEIGHT:
                return self._plain_move(model.random).propose(model, state)
            n_walkers = state.coords.shape[0]
            accepted = np.zeros(n_walkers, dtype=bool)
            every = np.arange(n_walkers)
            now = [state]  # the state after each half's update, read by the next half
            for mine, y, lp_y, blobs, log_ratio in self._transitions(
                lambda: (now[0].coords, now[0].log_prob), model.compute_log_prob_fn, model.random
            ):
                take = log_ratio > np.log(model.random.rand(len(y)))
                accepted[every[mine][take]] = True
                self.n_proposed += len(y)
                self.n_accepted += int(take.sum())
                new = emcee.State(y, log_prob=lp_y, blobs=blobs)
                now[0] = self.update(now[0], new, accepted, mine)
            return now[0], accepted

        def trial_acceptance(self, coords, log_prob, log_prob_fn, random, n_trials: int) -> float:
            """The mean acceptance probability of ``n_trials`` transitions from ``coords``.

            Each trial proposes for every walker from the same state (nothing is updated):
            ``log_prob_fn`` ((n, P) -> (n,)) is called ``n_trials · nsplits`` times, and
            ``random`` (a ``numpy.random.RandomState``) draws every choice, so the estimate
            is a deterministic function of the state and the generator's seed.
            """
            probability = []
            for _ in range(n_trials):
                for *_, log_ratio in self._transitions(
                    lambda: (coords, log_prob), lambda y: (log_prob_fn(y), None), random
                ):
                    probability.append(np.exp(np.minimum(log_ratio, 0.0)))
            return float(np.mean(np.concatenate(probability)))

        def _transitions(self, current, evaluate, random):
            """Propose a transition for each half-ensemble in turn, the other held fixed.

            ``current()`` gives the walkers' coordinates and log posterior; it is called
            again for each half, so the caller's acceptance of one half counts for the next.
            Yields the half's mask, the proposals ``y``, their log posterior and blobs
            (``evaluate(y)``) and the log acceptance ratio.
            """
            coords, _ = current()
            for move, _ in self.plain:
                move.setup(coords)
            split_of = np.arange(coords.shape[0]) % self.nsplits
            random.shuffle(split_of)
            for split in range(self.nsplits):
                coords, log_prob = current()
                mine = split_of == split
                x0 = coords[mine]
                rest = [coords[split_of == j] for j in range(self.nsplits) if j != split]
                s0 = self.surrogate(x0)
                y, s_y = self._inner_chain(x0, s0, rest, random)
                lp_y, blobs = evaluate(y)
                with np.errstate(invalid="ignore"):  # -inf - -inf outside the box: rejected
                    log_ratio = (lp_y - log_prob[mine]) - (s_y - s0)
                log_ratio = np.where(np.isnan(log_ratio), -np.inf, log_ratio)
                yield mine, y, lp_y, blobs, log_ratio

        def _inner_chain(self, x, s_x, rest, random, first_half=None):
            """INNER_STEPS DE + stretch steps on the surrogate, ``rest`` held fixed.

            The move types of the first half (``first_half``, or drawn) are run, then run
            again in reverse order (module docstring).
            """
            if first_half is None:
                first_half = [self._plain_move(random) for _ in range(INNER_STEPS // 2)]
            x, s_x = x.copy(), s_x.copy()
            for move in [*first_half, *reversed(first_half)]:
                y, log_factor = move.get_proposal(x, rest, random)
                s_y = self.surrogate(y)
                with np.errstate(invalid="ignore"):  # -inf - -inf: both outside, rejected
                    take = log_factor + s_y - s_x > np.log(random.rand(len(x)))
                x[take] = y[take]
                s_x[take] = s_y[take]
            return x, s_x

    return SurrogateTransitionMove
