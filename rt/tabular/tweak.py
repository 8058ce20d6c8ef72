"""Algorithm 1 (Adaptive Reward Tweaking) in the tabular worlds (paper, Sec. 4).

Loop (:func:`reward_tweaking`), one iteration::

    play trajectories with the behaviour policy (epsilon-greedy, seeded)  -> buffer B
    pairs  <- same-start ranked sub-trajectory pairs of B (best-versus-rest by default)
    u      <- max-margin LP over the pairs (or the logistic loss), r~ = u / gamma^t
    pi     <- gamma_optimal_policy(mdp, r~, gamma)     (backward induction, exact)
    cutting planes: roll pi out; while its trajectory is worse than the best one in B with
        the same start, add it to B (with the pair (best, found)), refit and re-plan

What made it work (measured on the puddle world and the chain, see tests/test_tweak.py)
-------------------------------------------------------------------------------------
* r~ is time-dependent, r~ (T + 1, S), fitted in ``u = gamma^t r~`` with ``|u| <= 1``
  (:mod:`rt.tabular.maxmargin`): same-start constraints do not depend on gamma.
* A single LP over sampled pairs leaves every unvisited ``(t, s)`` free, and the planner
  heads for them.  The greedy (reported) policy plans with unvisited entries fixed
  **pessimistically** at ``u = -1``; cutting planes then remove the stitched plans that look
  good under r~ but are worse in truth.  Each roll-out is a real episode and is counted.
* Exploration: the behaviour policy plans with the same fitted u but unvisited entries set
  **optimistically** to ``u = +1`` (``explore="optimistic"``, the default), then acts
  epsilon-greedily.  It visits new ``(t, s)`` systematically; ``explore="pessimistic"``
  (epsilon-greedy around the greedy policy only) is the plain reading of Algorithm 1 and
  finds the puddle world's exit much later, if at all.
* The policy starts as the plain gamma-agent's (``backward_induction(mdp, gamma)``).

Logged per iteration (:class:`IterationLog`): environment trajectories used so far, the true
total reward ``policy_value(mdp, pi, 1)`` of the greedy policy, its ranking accuracy on
held-out pairs (trajectories of a uniform random policy, not counted as training data), the
LP margin, the number of pairs and of cuts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rt.tabular.maxmargin import (
    build_design,
    ranking_accuracy,
    solve_logistic,
    solve_max_margin,
    u_to_r,
)
from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.surrogate import gamma_optimal_policy
from rt.tabular.trajectories import (
    Pairs,
    Trajectories,
    make_pairs,
    sample_trajectories,
)

#: Two true returns closer than this are equal (cutting-plane test).
RETURN_ATOL = 1e-9


@dataclass(frozen=True)
class TweakConfig:
    """Settings of :func:`reward_tweaking` (Algorithm 1), the same words and defaults as
    ``rt tabular tweak`` (whose ``Config`` nests this one: ``--n-iterations``, ``--epsilon``, ...).

    Attributes
    ----------
    n_iterations : iterations of Algorithm 1.
    trajectories_per_iteration : episodes played per iteration with the behaviour policy.
    epsilon : probability of a uniformly random action of the behaviour policy.
    explore : ``"optimistic"`` (behaviour plans with unvisited u = +bound) or
        ``"pessimistic"`` (epsilon-greedy around the greedy policy).
    fit : ``"lp"`` (max-margin, HiGHS) or ``"logistic"`` (eq. (loss), L-BFGS).
    pairing : ``"best"`` (best-versus-rest per same-start group) or ``"all"``.
    max_pairs : subsample at most this many pairs per refit (cut pairs always kept).
    cutting_planes : add the (best, found) pair when the greedy roll-out is worse.
    max_cuts : cutting-plane rounds per iteration.
    bound : box on u.
    logistic_maxiter : L-BFGS iterations per logistic refit.
    n_holdout : held-out trajectories (uniform random policy) for the ranking accuracy.
    seed : seed of every random choice.
    stop_when_optimal : stop once the greedy policy's true total reaches ``optimal_total``
        (only when ``optimal_total`` is given to :func:`reward_tweaking`, which uses it for
        nothing else: for reporting sample counts).
    """

    n_iterations: int = field(default=60, metadata={"help": "iterations of Algorithm 1"})
    trajectories_per_iteration: int = field(
        default=10, metadata={"help": "episodes played per iteration by the behaviour policy"}
    )
    epsilon: float = field(
        default=0.1, metadata={"help": "probability of a random action of the behaviour policy"}
    )
    explore: str = field(
        default="optimistic",
        metadata={"help": "behaviour: optimistic (unvisited u = +bound) or pessimistic",
                  "choices": ("optimistic", "pessimistic")},
    )
    fit: str = field(
        default="lp", metadata={"help": "r~ fit", "choices": ("lp", "logistic")}
    )
    pairing: str = field(
        default="best",
        metadata={"help": "pairs: best-versus-rest per start, or all", "choices": ("best", "all")},
    )
    max_pairs: int = field(default=20_000, metadata={"help": "pairs per refit, at most"})
    cutting_planes: bool = field(
        default=True, metadata={"help": "add (best, found) when the greedy roll-out is worse"}
    )
    max_cuts: int = field(default=30, metadata={"help": "cutting-plane rounds per iteration"})
    bound: float = field(default=1.0, metadata={"help": "box |u| <= bound"})
    logistic_maxiter: int = field(
        default=200, metadata={"help": "L-BFGS iterations per logistic refit"}
    )
    n_holdout: int = field(
        default=100, metadata={"help": "held-out random-policy trajectories for the accuracy"}
    )
    seed: int = field(default=0, metadata={"help": "seed of every random choice"})
    stop_when_optimal: bool = field(
        default=True, metadata={"help": "stop once the greedy total reaches the (known) optimum"}
    )

    def __post_init__(self) -> None:
        for name in ("n_iterations", "trajectories_per_iteration", "max_pairs", "n_holdout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} = {v!r}, expected an integer >= 1")
        if (
            isinstance(self.max_cuts, bool)
            or not isinstance(self.max_cuts, int)
            or self.max_cuts < 0
        ):
            raise ValueError(f"max_cuts = {self.max_cuts!r}, expected an integer >= 0")
        if not (0.0 <= self.epsilon <= 1.0):
            raise ValueError(f"epsilon = {self.epsilon!r}, expected a probability in [0, 1]")
        if self.explore not in ("optimistic", "pessimistic"):
            raise ValueError(f"explore = {self.explore!r}, expected 'optimistic' or 'pessimistic'")
        if self.fit not in ("lp", "logistic"):
            raise ValueError(f"fit = {self.fit!r}, expected 'lp' or 'logistic'")
        if self.pairing not in ("best", "all"):
            raise ValueError(f"pairing = {self.pairing!r}, expected 'best' or 'all'")
        if not (self.bound > 0 and np.isfinite(self.bound)):
            raise ValueError(f"bound = {self.bound!r}, expected a finite number > 0")


@dataclass(frozen=True)
class IterationLog:
    """One row of the log of :func:`reward_tweaking`.

    ``n_trajectories`` counts every environment episode so far (behaviour episodes and
    cutting-plane roll-outs); ``total`` is the greedy policy's exact true total reward;
    ``accuracy`` its ranking accuracy on the held-out pairs; ``margin`` the LP margin in u
    (NaN for the logistic fit or before the first fit); ``best_return`` the best total in B.
    """

    iteration: int
    n_trajectories: int
    total: float
    accuracy: float
    margin: float
    n_pairs: int
    n_cuts: int
    best_return: float


@dataclass(frozen=True, eq=False)
class TweakResult:
    """Result of :func:`reward_tweaking`.

    Attributes
    ----------
    u : (T + 1, S) the final fitted ``u = gamma^t r~`` with unvisited entries at ``-bound``.
    policy : (T, S) the final greedy gamma-policy for r~.
    log : one :class:`IterationLog` per iteration.
    buffer : every trajectory played.
    visited : (T + 1, S) bool, the ``(t, s)`` visited by the buffer.
    gamma : the discount; ``plain_total``: true total of the plain gamma-agent.
    """

    u: np.ndarray
    policy: np.ndarray
    log: list[IterationLog]
    buffer: Trajectories
    visited: np.ndarray
    gamma: float
    plain_total: float
    config: TweakConfig = field(default_factory=TweakConfig)

    @property
    def r_tilde(self) -> np.ndarray:
        """r~ (T + 1, S) = u / gamma^t (absolute time; row T is the terminal reward)."""
        return u_to_r(self.u, self.gamma)

    @property
    def totals(self) -> np.ndarray:
        """(iterations,) true total reward of the greedy policy after each iteration."""
        return np.array([row.total for row in self.log])

    def trajectories_to_reach(self, target: float, atol: float = 1e-9) -> int | None:
        """Episodes used when the greedy total first reached ``target`` (None if never)."""
        for row in self.log:
            if row.total >= target - atol:
                return row.n_trajectories
        return None


def epsilon_greedy(policy: np.ndarray, A: int, epsilon: float) -> np.ndarray:
    """(T, S, A) probabilities: ``1 - epsilon`` on ``policy`` (T, S) plus ``epsilon / A`` each."""
    probs = np.full(policy.shape + (A,), epsilon / A)
    np.put_along_axis(probs, policy[..., None], 1.0 - epsilon + epsilon / A, axis=-1)
    return probs


def _fit(
    buffer: Trajectories,
    pairs: Pairs,
    gamma: float,
    visited: np.ndarray,
    cfg: TweakConfig,
) -> tuple[np.ndarray, float]:
    """Fit u (T + 1, S) on ``pairs``; unvisited entries fixed at ``-bound``. Returns (u, margin)."""
    des = build_design(buffer, pairs, gamma, time_dependent=True, parametrization="u")
    fixed = ~visited
    if cfg.fit == "lp":
        w, info = solve_max_margin(
            des.D,
            norm="linf",
            bound=cfg.bound,
            fixed_mask=fixed.ravel(),
            fixed_values=np.full(fixed.size, -cfg.bound),
        )
        return w.reshape(visited.shape), info["margin"]
    w, _ = solve_logistic(des.D, maxiter=cfg.logistic_maxiter)
    w = w.reshape(visited.shape)
    span = float(np.ptp(w[visited])) if visited.any() else 1.0
    lo = float(w[visited].min()) if visited.any() else 0.0
    w[fixed] = lo - max(span, 1.0)  # pessimistic: below every visited value
    return w, float("nan")


def _pairs_with_cuts(
    buffer: Trajectories, cuts: list[tuple[int, int]], cfg: TweakConfig, rng: np.random.Generator
) -> Pairs:
    pairs = make_pairs(buffer, pairing=cfg.pairing, max_pairs=cfg.max_pairs, rng=rng)
    if not cuts:
        return pairs
    i, j = np.array(cuts, dtype=np.int64).T
    G = buffer.returns()[:, 0]
    zero = np.zeros(len(i), dtype=np.int64)
    cut = Pairs(i=i, n=zero, j=j, m=zero, R_i=G[i], R_j=G[j], tie=np.zeros(len(i), bool))
    return Pairs(
        *(
            np.concatenate([getattr(pairs, f), getattr(cut, f)])
            for f in ("i", "n", "j", "m", "R_i", "R_j", "tie")
        )
    )


def reward_tweaking(
    mdp: MDP,
    gamma: float,
    cfg: TweakConfig | None = None,
    *,
    optimal_total: float | None = None,
) -> TweakResult:
    """Run Algorithm 1 with a time-dependent r~ (T + 1, S) learned from ranked sub-trajectories.

    Parameters
    ----------
    mdp : the MDP (true reward; the planner only sees r~).
    gamma : the planner's discount, in (0, 1] (at gamma = 0 no r~ ranks all trajectories,
        the paper's Proposition).
    cfg : settings (:class:`TweakConfig`).
    optimal_total : the known optimal total, used only to stop early when
        ``cfg.stop_when_optimal`` (never by the algorithm itself).

    Returns
    -------
    TweakResult (same seed, same result).
    """
    cfg = TweakConfig() if cfg is None else cfg
    g = check_gamma(gamma)
    if g == 0.0:
        raise ValueError("gamma = 0.0: no r~ ranks all trajectories at gamma = 0 (Proposition)")
    rng = np.random.default_rng(cfg.seed)
    hold_rng = np.random.default_rng([cfg.seed, 1])
    T, S, A = mdp.T, mdp.S, mdp.A
    holdout = sample_trajectories(mdp, np.full((T, S, A), 1.0 / A), cfg.n_holdout, hold_rng)
    hold_pairs = make_pairs(holdout)

    plain = backward_induction(mdp, g).policy
    plain_total = policy_value(mdp, plain, 1.0)
    greedy = plain.copy()
    behaviour = plain.copy()
    u = np.full((T + 1, S), -cfg.bound)
    buffer: Trajectories | None = None
    cuts: list[tuple[int, int]] = []
    n_traj = 0
    log: list[IterationLog] = []
    for it in range(cfg.n_iterations):
        new = sample_trajectories(
            mdp, epsilon_greedy(behaviour, A, cfg.epsilon), cfg.trajectories_per_iteration, rng
        )
        n_traj += new.K
        buffer = new if buffer is None else buffer.concat(new)
        margin, n_pairs, n_cuts = float("nan"), 0, 0
        for _ in range(cfg.max_cuts + 1):
            visited = buffer.visited()
            pairs = _pairs_with_cuts(buffer, cuts, cfg, rng)
            if len(pairs) == 0 or (~pairs.tie).sum() == 0:
                break
            u, margin = _fit(buffer, pairs, g, visited, cfg)
            n_pairs = len(pairs)
            greedy = gamma_optimal_policy(mdp, u_to_r(u, g), g)
            if not cfg.cutting_planes or n_cuts >= cfg.max_cuts:
                break
            found = sample_trajectories(mdp, greedy, 1, rng)
            G0 = buffer.returns()[:, 0]
            same = buffer.states[:, 0] == found.states[0, 0]
            best = int(np.flatnonzero(same)[np.argmax(G0[same])]) if same.any() else -1
            if best < 0 or found.returns()[0, 0] >= G0[best] - RETURN_ATOL:
                break
            n_traj += 1
            buffer = buffer.concat(found)
            cuts.append((best, buffer.K - 1))
            n_cuts += 1
        if buffer is not None and n_pairs:
            # optimism for unvisited (t, s), with a small seeded jitter to break ties at random
            bonus = cfg.bound * (1.0 + 1e-3 * rng.random(u.shape))
            u_opt = np.where(buffer.visited(), u, bonus)
            behaviour = (
                gamma_optimal_policy(mdp, u_to_r(u_opt, g), g)
                if cfg.explore == "optimistic"
                else greedy
            )
        total = policy_value(mdp, greedy, 1.0)
        acc = (
            ranking_accuracy(holdout, hold_pairs, u_to_r(u, g), g)
            if n_pairs and len(hold_pairs) and (~hold_pairs.tie).any()
            else float("nan")
        )
        log.append(
            IterationLog(
                iteration=it,
                n_trajectories=n_traj,
                total=total,
                accuracy=acc,
                margin=margin,
                n_pairs=n_pairs,
                n_cuts=n_cuts,
                best_return=float(buffer.returns()[:, 0].max()),
            )
        )
        if cfg.stop_when_optimal and optimal_total is not None and total >= optimal_total - 1e-9:
            break
    if buffer is None:  # unreachable: n_iterations >= 1 is validated
        raise RuntimeError("no trajectory was played")
    return TweakResult(
        u=u,
        policy=greedy,
        log=log,
        buffer=buffer,
        visited=buffer.visited(),
        gamma=g,
        plain_total=plain_total,
        config=cfg,
    )
