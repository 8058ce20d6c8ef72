"""Algorithm 1 (Adaptive Reward Tweaking) in the tabular worlds (paper, Sec. 4, "Learning the
Surrogate Objective", Remark "tabular", eq. (loss), Algorithm 1).

Loop (:func:`reward_tweaking`), one iteration::

    play trajectories with the behaviour policy (epsilon-greedy, seeded)   -> buffer B
    pairs <- ranked sub-trajectory pairs of B (same-start or all-offset, best or all)
    r~    <- max-margin LP / QP or logistic loss (eq. (loss)) over the pairs
    pi    <- gamma-optimal policy for r~          (backward induction at the agent's gamma)
    cutting planes: roll pi out; while its trajectory is worse than the best one in B with
        the same start, add it to B with the pair (best, found), refit and re-plan

Parametrizations (``param``), each named for what it is
-------------------------------------------------------
* ``"stationary"`` (the default; the paper's Remark "tabular"): a state reward ``r~(s)`` (S,),
  linear in the discounted occupancy ``phi(tau^n)[s] = sum_{t>=n} gamma^(t-n) 1(s = s_t)``.
  The features, hence the learned r~, depend on gamma.  The planner sees ``R[t, s, a] =
  r~(s)`` and ``R_T = r~`` (as :mod:`rt.tabular.existence`, ``form="state"``).
* ``"time"``: ``r~(s, t)`` (T + 1, S) directly, features ``gamma^(t-n) 1(s = s_t, t)``; the box
  is on r~ itself, so the constraints of a split at depth d carry a factor ``gamma^d``.
* ``"theorem2"``: the earlier code's ``r~(s, t) = u(s, t) / gamma^t`` with the box on u.  The
  planner then maximizes ``sum_t u(s_t, t)``, undiscounted, and same-start pairs do not
  involve gamma at all: this is Theorem 2's construction with a learned u, not a short-horizon
  agent guided by a reasonable reward.  Kept as the comparison it is; its magnitude
  ``max |r~| ~ B gamma^-T`` is reported (:attr:`TweakResult.r_scale`).  Needs gamma > 0.

Losses (``loss``)
-----------------
* ``"lp"``: ``max m  s.t.  D w >= m,  |w_i| <= B`` (HiGHS; :func:`~rt.tabular.maxmargin.
  solve_max_margin`).  ``m <= 1e-9``: the pairs are not strictly separable (flag).
* ``"qp"``: ``min ||w||^2  s.t.  D w >= 1  [, |w_i| <= B]`` (Clarabel;
  :func:`~rt.tabular.maxmargin.solve_box_qp`), the L2 max-margin direction.  Infeasible ->
  flag ``not_separable``; feasible only without the box -> flag ``box_too_small``.  In both
  cases the refit falls back to the soft-margin QP (hinge, weight :data:`QP_SOFT_C`) so that
  the loop can go on, and the flag is logged: that r~ does not rank all its pairs.
* ``"logistic"``: the negative log of eq. (loss), ``mean_p log(1 + exp(-D_p w))``, by L-BFGS
  (L-BFGS-B with the box when ``bound > 0``).  Logged with the normalized direction's margin
  ``min_p D_p w / ||w||_2`` (by Soudry et al. the direction tends to the L2 max-margin one).

``bound = B``: the box on every entry (on u for ``theorem2``), the paper's future work on reward
clipping.  ``bound = 0`` (the default) means no box for ``qp`` and ``logistic``; the LP is
homogeneous in w and needs a normalization, so for it ``bound = 0`` means ``B = 1`` (a box that
changes nothing but the scale).  With a box, ``max |r~| <= B`` (times ``gamma^-T`` for theorem2).
The LP, the planner and the ranking accuracy work in units of the box (positive scaling
changes no policy), so any ``B`` in ``(0, MAX_BOUND]`` gives the LP's answer at ``B = 1``, the
reported r~ and margin times ``B``; a larger ``bound`` is refused (:data:`MAX_BOUND`).

Unvisited entries (states, or ``(t, s)``, that no trajectory in B occupies) appear in no pair:
the greedy planner sees them **pessimistically** (``-B``, or below every learned value when
there is no box), the behaviour policy **optimistically** (``+B``, or above), which makes it
explore them (``explore="optimistic"``).

Pairs (``pairs``, ``pairing``; eq. (diff objective))
----------------------------------------------------
``"same-start"``: sub-trajectories with the same start state and start time only;
``"all-offset"``: the paper's any ``(i, n)`` against any ``(j, m)``.  ``pairing="best"``:
best-versus-rest within each group (for all-offset: one group); ``"all"``: every two (for
all-offset drawn at random, :func:`~rt.tabular.trajectories.make_pairs`).  Stored in the
result's config and printed by ``rt tabular tweak``.

Honesty rules
-------------
* The known optimum ``v_1^*`` is never used by the algorithm.  It is computed (exact backward
  induction of the true MDP) only to *report* whether the gamma-agent with the learned r~
  reaches it; ``stop_when_optimal`` (off by default) stops early when it does, for demos only.
* ``stop="patience"`` (a rule the learner can apply): stop once the greedy policy and the
  buffer's best return have not changed for ``patience`` iterations and no cut was added.
* Solver failures raise :class:`~rt.tabular.maxmargin.MaxMarginError` naming solver and
  status; flags (not separable, box too small) are logged per iteration and summarized in
  :attr:`TweakResult.status`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rt.tabular.maxmargin import (
    build_design,
    ranking_accuracy,
    solve_box_qp,
    solve_logistic,
    solve_max_margin,
)
from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.planmargin import (
    check_deterministic,
    data_plan,
    fit_plan_logistic,
    fit_plan_margin,
)
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.surrogate import gamma_optimal_policy
from rt.tabular.trajectories import (
    Pairs,
    Trajectories,
    make_pairs,
    sample_trajectories,
)

#: Two true returns closer than this are equal (cutting-plane test, reaching the optimum).
RETURN_ATOL = 1e-9
#: Names of the parametrizations, losses, pair offsets and pairings.
PARAMS = ("stationary", "time", "theorem2")
#: The paper's ranking losses (eq. (loss) is ``logistic``; ``lp`` and ``qp`` its max-margin
#: variants), and the plan losses of :mod:`rt.tabular.planmargin` (issue 30), not the paper's.
PAPER_LOSSES = ("lp", "qp", "logistic")
PLAN_LOSSES = ("plan-margin", "plan-logistic")
LOSSES = PAPER_LOSSES + PLAN_LOSSES
#: Behaviour policies (``explore``) and schedules of the random-action rate (``epsilon``).
EXPLORES = ("optimistic", "pessimistic", "count", "frontier")
SCHEDULES = ("constant", "linear", "exponential")
OFFSETS = ("same-start", "all-offset")
PAIRINGS = ("best", "all")
#: The largest box ``bound`` accepted.  The fit, the planner and the accuracy work in units of
#: the box, so only the reported absolute numbers can overflow, first the margin
#: ``B * m`` with ``m <= max_p ||D_p||_1 <= 2 (T + 1)``.  Measured on the puddle world (lp,
#: stationary and time, gamma 0.9 and 0.99): the policy of ``B = 1`` up to B = 4.6e307 to
#: 9.9e307, an infinite margin above.  1e300 keeps ``2 (T + 1) B`` finite for every horizon
#: that backward induction accepts (``T <= 1.7e7`` under ``MAX_SOLVE_BYTES``).
MAX_BOUND = 1e300
#: Weight C of the soft-margin fallback of the QP (``min ||w||^2 + C mean hinge``), used only
#: when the hard-margin QP is flagged (not separable / box too small); the flag is kept.
QP_SOFT_C = 1e3


@dataclass(frozen=True)
class TweakConfig:
    """Settings of :func:`reward_tweaking` (Algorithm 1), the same words and defaults as
    ``rt tabular tweak`` (whose ``Config`` nests this one: ``--param``, ``--loss``, ...).

    Attributes
    ----------
    param : ``"stationary"`` r~(s) (default, the paper's Remark), ``"time"`` r~(s, t), or
        ``"theorem2"`` (u / gamma^t; the comparison).  See the module docstring.
    loss : the paper's ranking losses ``"lp"`` (max-margin, HiGHS), ``"qp"`` (hard-margin
        QP, Clarabel) or ``"logistic"`` (eq. (loss), L-BFGS; the paper's own), or the plan
        losses ``"plan-margin"`` (LP, HiGHS) / ``"plan-logistic"`` (its soft, eq. (loss)-family
        version): the best trajectory in the data gamma-optimal with a margin under the
        planner's model (:mod:`rt.tabular.planmargin`; stationary or time, deterministic P).
    pairs : ``"same-start"`` or ``"all-offset"`` (eq. (diff objective)).
    pairing : ``"best"`` (best-versus-rest per group) or ``"all"``.
    bound : box ``|r~| <= B`` on every entry (on u for theorem2); 0 = none (qp, logistic),
        ``B = 1`` for the (homogeneous) LP; at most :data:`MAX_BOUND`.
    n_iterations : iterations of Algorithm 1 (at most).
    trajectories_per_iteration : episodes played per iteration with the behaviour policy.
    epsilon : probability of a uniformly random action of the behaviour policy.
    epsilon_schedule, epsilon_final : ``"constant"`` (``epsilon`` at every iteration),
        ``"linear"`` or ``"exponential"`` from ``epsilon`` at the first iteration to
        ``epsilon_final`` at the last (:func:`epsilon_at`).
    explore : ``"optimistic"`` (behaviour plans with unvisited entries high),
        ``"pessimistic"`` (epsilon-greedy around the greedy policy: the plain reading) or
        ``"count"`` (directed: the behaviour plans with ``r~ + bonus / sqrt(1 + N(t, s))``,
        ``N`` the visits of ``(t, s)`` in the buffer; optimism that decays with visits) or
        ``"frontier"`` (directed: each episode plans to a least-visited ``(t, s)`` that the
        model can reach, ties at random, then follows the greedy policy; :func:`frontier_policy`).
    bonus : the count bonus at ``N = 0``, in units of the box (``explore="count"``).
    max_pairs : subsample at most this many pairs per refit (cut pairs always kept).
    cutting_planes : add the (best, found) pair when the greedy roll-out is worse.
    max_cuts : cutting-plane rounds per iteration.
    plan_candidates : plan losses: how many best distinct trajectories to try, in decreasing
        return, until one can be made gamma-optimal (:func:`_plan_fit`).
    logistic_maxiter : L-BFGS iterations per logistic refit.
    patience : stop when nothing changed for this many iterations (0: never).
    n_holdout : held-out trajectories (uniform random policy) for the ranking accuracy.
    seed : seed of every random choice.
    stop_when_optimal : stop once the greedy total reaches the known optimum: demos only
        (a learner does not know v*), off by default.
    """

    param: str = field(
        default="stationary",
        metadata={"help": "r~ parametrization: stationary r~(s) (the paper's Remark), time "
                          "r~(s, t), or theorem2 u/gamma^t (the old result, for comparison)",
                  "choices": PARAMS},
    )
    loss: str = field(
        default="lp",
        metadata={"help": "fit: the paper's ranking losses, max-margin lp (HiGHS), hard-margin "
                          "qp (Clarabel) or the paper's logistic eq. (loss) (L-BFGS); or "
                          "plan-margin (LP) / plan-logistic (soft): the best trajectory in the "
                          "data gamma-optimal with a margin under the planner's model P",
                  "choices": LOSSES},
    )
    pairs: str = field(
        default="same-start",
        metadata={"help": "ranked pairs: same-start (same state and time) or all-offset "
                          "(any n, m; the paper's eq. (diff objective))", "choices": OFFSETS},
    )
    pairing: str = field(
        default="best",
        metadata={"help": "best-versus-rest per group, or all pairs", "choices": PAIRINGS},
    )
    bound: float = field(
        default=0.0,
        metadata={"help": "box |r~| <= B on every entry (on u for theorem2), at most 1e300; "
                          "0 = no box for qp and logistic, B = 1 (a normalization) for the "
                          "homogeneous lp and the plan losses, whose policy is the same at "
                          "every B"},
    )
    n_iterations: int = field(default=30, metadata={"help": "iterations of Algorithm 1"})
    trajectories_per_iteration: int = field(
        default=10, metadata={"help": "episodes played per iteration by the behaviour policy"}
    )
    epsilon: float = field(
        default=0.1, metadata={"help": "probability of a random action of the behaviour policy "
                                       "(at the first iteration, with a schedule)"}
    )
    epsilon_schedule: str = field(
        default="constant",
        metadata={"help": "random-action rate over the iterations: constant, or linear / "
                          "exponential from --epsilon to --epsilon-final", "choices": SCHEDULES},
    )
    epsilon_final: float = field(
        default=0.0, metadata={"help": "random-action rate at the last iteration (linear, "
                                       "exponential: > 0)"}
    )
    explore: str = field(
        default="optimistic",
        metadata={"help": "behaviour: optimistic (unvisited entries high), pessimistic, "
                          "count (plans with r~ + bonus / sqrt(1 + visits of (t, s))), or "
                          "frontier (each episode plans to a least-visited reachable (t, s), "
                          "then greedy)",
                  "choices": EXPLORES},
    )
    bonus: float = field(
        default=1.0, metadata={"help": "count bonus at zero visits, in units of the box "
                                       "(--explore count)"}
    )
    max_pairs: int = field(default=20_000, metadata={"help": "pairs per refit, at most"})
    cutting_planes: bool = field(
        default=True, metadata={"help": "add (best, found) when the greedy roll-out is worse"}
    )
    max_cuts: int = field(default=10, metadata={"help": "cutting-plane rounds per iteration"})
    plan_candidates: int = field(
        default=5,
        metadata={"help": "plan losses: when no r~ makes the best trajectory gamma-optimal, "
                          "try the next best distinct ones, this many in all"},
    )
    logistic_maxiter: int = field(
        default=50, metadata={"help": "L-BFGS iterations per logistic refit (warm-started)"}
    )
    patience: int = field(
        default=5,
        metadata={"help": "stop when the greedy policy, the best return and the cuts did not "
                          "change for this many iterations (0: run all iterations)"},
    )
    n_holdout: int = field(
        default=100, metadata={"help": "held-out random-policy trajectories for the accuracy"}
    )
    seed: int = field(default=0, metadata={"help": "seed of every random choice"})
    stop_when_optimal: bool = field(
        default=False,
        metadata={"help": "DEMOS ONLY: stop once the greedy total reaches the known optimum "
                          "v* (a learner does not know v*; off by default and in the study)"},
    )

    def __post_init__(self) -> None:
        for name in ("n_iterations", "trajectories_per_iteration", "max_pairs", "n_holdout",
                     "plan_candidates"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} = {v!r}, expected an integer >= 1")
        for name in ("max_cuts", "patience"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} = {v!r}, expected an integer >= 0")
        for name in ("epsilon", "epsilon_final"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (
                0.0 <= v <= 1.0
            ):
                raise ValueError(f"{name} = {v!r}, expected a probability in [0, 1]")
        if self.epsilon_schedule == "exponential" and not (self.epsilon > 0
                                                           and self.epsilon_final > 0):
            raise ValueError(
                f"epsilon_final = {self.epsilon_final!r} with epsilon = {self.epsilon!r}: the "
                "exponential schedule needs both > 0"
            )
        b = self.bonus
        if isinstance(b, bool) or not isinstance(b, (int, float, np.floating)) or not (
            np.isfinite(b) and b >= 0
        ):
            raise ValueError(f"bonus = {b!r}, expected a finite number >= 0")
        if self.loss in PLAN_LOSSES and self.param not in ("stationary", "time"):
            raise ValueError(f"param = {self.param!r} with loss = {self.loss!r}: the plan "
                             "losses take param 'stationary' or 'time'")
        for name, allowed in (("param", PARAMS), ("loss", LOSSES), ("pairs", OFFSETS),
                              ("pairing", PAIRINGS), ("explore", EXPLORES),
                              ("epsilon_schedule", SCHEDULES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} = {getattr(self, name)!r}, expected one of {allowed}")
        b = self.bound
        if isinstance(b, bool) or not isinstance(b, (int, float, np.floating)) or not (
            np.isfinite(b) and b >= 0
        ):
            raise ValueError(f"bound = {b!r}, expected a finite number >= 0 (0 = no box)")
        if b > MAX_BOUND:
            raise ValueError(
                f"bound={b!r}: above MAX_BOUND = {MAX_BOUND:g}, the largest box whose margins "
                "stay finite in float64 (the lp's answer does not depend on the box: any "
                "bound in (0, 1e300] gives the same policy)"
            )

    @property
    def box(self) -> float | None:
        """The box ``B``: ``bound``, or with ``bound == 0`` None (qp, logistic) or 1 (lp and
        the plan losses)."""
        if self.bound > 0:
            return float(self.bound)
        return None if self.loss in ("qp", "logistic") else 1.0


@dataclass(frozen=True)
class IterationLog:
    """One row of the log of :func:`reward_tweaking`.

    ``n_trajectories`` counts every environment episode so far (behaviour episodes and
    cutting-plane roll-outs); ``total`` is the greedy policy's exact true total reward (an
    oracle for reporting, never seen by the learner); ``accuracy`` the learned r~'s ranking
    accuracy on held-out pairs; ``margin`` the smallest ``D_p w`` of the fit on its pairs,
    ``direction_margin`` the same over ``||w||_2``; ``fit_status`` ``"optimal"``,
    ``"not_separable"``, ``"box_too_small"``, ``"logistic"`` or ``"no_pairs"``.
    """

    iteration: int
    n_trajectories: int
    total: float
    accuracy: float
    margin: float
    direction_margin: float
    fit_status: str
    n_pairs: int
    n_cuts: int
    best_return: float


@dataclass(frozen=True, eq=False)
class TweakResult:
    """Result of :func:`reward_tweaking`.

    Attributes
    ----------
    w : the last learned weights in the solved parametrization: (S,) for ``stationary``,
        (T + 1, S) for ``time`` (r~ itself) and ``theorem2`` (u); unvisited entries filled
        pessimistically.  None when no fit ever succeeded (then nothing was learned).
    r_tilde : (T + 1, S) the reward the planner used (row T terminal), None as ``w``.
    policy : (T, S) the final greedy gamma-policy.
    log : one :class:`IterationLog` per iteration.
    buffer : every trajectory played; ``visited``: (S,) or (T + 1, S) bool.
    gamma, plain_total : the discount and the plain gamma-agent's true total.
    optimal_total : ``v_1^*`` (exact, for reporting only).
    config : the settings (parametrization, loss, pairs and pairing included).
    """

    w: np.ndarray | None
    r_tilde: np.ndarray | None
    policy: np.ndarray
    log: list[IterationLog]
    buffer: Trajectories
    visited: np.ndarray
    gamma: float
    plain_total: float
    optimal_total: float
    r_max: float
    config: TweakConfig = field(default_factory=TweakConfig)

    @property
    def totals(self) -> np.ndarray:
        """(iterations,) true total reward of the greedy policy after each iteration."""
        return np.array([row.total for row in self.log])

    @property
    def final_total(self) -> float:
        """True total reward of the final greedy policy (exact)."""
        return float(self.log[-1].total)

    @property
    def reached_optimum(self) -> bool:
        """Whether the final gamma-agent with the learned r~ earns ``v_1^*`` (exact check)."""
        return bool(self.final_total >= self.optimal_total - RETURN_ATOL)

    @property
    def learned(self) -> bool:
        """Whether any r~ was learned at all (False when every fit was flagged)."""
        return self.w is not None

    @property
    def status(self) -> str:
        """``"reached_optimum"``, ``"not_optimal"``, or ``"nothing_learned (<flag>)"``."""
        if not self.learned:
            flags = sorted({row.fit_status for row in self.log})
            return f"nothing_learned ({', '.join(flags)})"
        return "reached_optimum" if self.reached_optimum else "not_optimal"

    @property
    def separable(self) -> bool:
        """The last fit ranked all its pairs with a positive margin."""
        row = self.log[-1]
        return bool(row.fit_status in ("optimal", "logistic") and row.margin > 0)

    @property
    def r_scale(self) -> float:
        """``max |r~| / max |r|`` of the planner's reward over visited entries (NaN if none)."""
        if self.r_tilde is None:
            return float("nan")
        vis = self.visited if self.visited.ndim == 2 else np.broadcast_to(
            self.visited, self.r_tilde.shape)
        return float(np.abs(self.r_tilde[vis]).max() / self.r_max) if vis.any() else float("nan")

    def trajectories_to_reach(self, target: float, atol: float = RETURN_ATOL) -> int | None:
        """Episodes used when the greedy total first reached ``target`` (None if never)."""
        for row in self.log:
            if row.total >= target - atol:
                return row.n_trajectories
        return None


def epsilon_at(cfg: TweakConfig, iteration: int) -> float:
    """The random-action rate of ``iteration`` (0-based) under ``cfg.epsilon_schedule``:
    ``epsilon``, or linear / geometric from ``epsilon`` (first) to ``epsilon_final`` (last)."""
    if cfg.epsilon_schedule == "constant" or cfg.n_iterations == 1:
        return float(cfg.epsilon)
    f = iteration / (cfg.n_iterations - 1)
    if cfg.epsilon_schedule == "linear":
        return float(cfg.epsilon + f * (cfg.epsilon_final - cfg.epsilon))
    return float(cfg.epsilon * (cfg.epsilon_final / cfg.epsilon) ** f)


def visit_counts(buffer: Trajectories) -> np.ndarray:
    """(T + 1, S) how often each ``(t, s)`` occurs in ``buffer`` (the count bonus's N)."""
    counts = np.zeros((buffer.T + 1, buffer.S))
    t_idx = np.broadcast_to(np.arange(buffer.T + 1), buffer.states.shape)
    ok = buffer.states >= 0
    np.add.at(counts, (t_idx[ok], buffer.states[ok]), 1.0)
    return counts


def reachable_times(mdp: MDP) -> np.ndarray:
    """(T + 1, S) bool: ``(t, s)`` reachable from ``mu`` under some actions (support of P)."""
    P = mdp.dense_P() > 0
    out = np.zeros((mdp.T + 1, mdp.S), dtype=bool)
    out[0] = mdp.mu > 0
    for t in range(mdp.T):
        out[t + 1] = P[out[t]].any(axis=(0, 1))
    return out


def frontier_policy(mdp: MDP, target: tuple[int, int], after: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
    """(T, S) a policy that maximizes the probability of being in ``target = (t*, s*)`` at
    time ``t*`` (backward induction of that indicator, gamma = 1; ties between actions broken
    at random, so that repeated visits take different paths), and follows ``after`` (T, S)
    from ``t*`` on."""
    t_star, s_star = target
    P = mdp.dense_P()
    pol = np.array(after, dtype=np.int64, copy=True)
    v = np.zeros(mdp.S)
    v[s_star] = 1.0
    for t in range(t_star - 1, -1, -1):
        q = P @ v  # (S, A)
        best = q >= q.max(axis=1, keepdims=True) - 1e-12
        pol[t] = np.argmax(best * rng.random(best.shape), axis=1)
        v = q.max(axis=1)
    return pol


def epsilon_greedy(policy: np.ndarray, A: int, epsilon: float) -> np.ndarray:
    """(T, S, A) probabilities: ``1 - epsilon`` on ``policy`` (T, S) plus ``epsilon / A`` each."""
    probs = np.full(policy.shape + (A,), epsilon / A)
    np.put_along_axis(probs, policy[..., None], 1.0 - epsilon + epsilon / A, axis=-1)
    return probs


# ---------------------------------------------------------------------------------- pieces
def visited_mask(buffer: Trajectories, param: str) -> np.ndarray:
    """(S,) for ``stationary`` (states occupied at any t), else (T + 1, S) (``(t, s)`` pairs)."""
    vis = buffer.visited()
    return vis.any(axis=0) if param == "stationary" else vis


def design_matrix(buffer: Trajectories, pairs: Pairs, gamma: float, param: str):
    """The feature-difference rows ``phi(tau_i^n) - phi(tau_j^m)`` of the strict pairs in the
    features of ``param`` (module docstring): :class:`~rt.tabular.maxmargin.Design`."""
    if param == "stationary":
        return build_design(buffer, pairs, gamma, time_dependent=False, parametrization="r")
    if param == "time":
        return build_design(buffer, pairs, gamma, time_dependent=True, parametrization="r")
    return build_design(buffer, pairs, gamma, time_dependent=True, parametrization="u")


def planner_reward(w: np.ndarray, param: str, gamma: float, T: int) -> np.ndarray:
    """(T + 1, S) the reward the gamma-planner sees for weights ``w`` of ``param``.

    ``stationary``: ``r~(s)`` at every t (row T terminal); ``time``: ``w``; ``theorem2``:
    ``w / gamma^t`` (ValueError naming the overflow when it is not finite).
    """
    if param == "stationary":
        return np.broadcast_to(w, (T + 1, w.shape[0])).copy()
    if param == "time":
        return w.copy()
    scale = gamma ** -np.arange(T + 1, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        r = w * scale[:, None]
    if not np.all(np.isfinite(r)):
        raise ValueError(f"theorem2: r~ = u / gamma^t overflows at gamma = {gamma!r}, T = {T}")
    return r


@dataclass(frozen=True)
class Fit:
    """One refit: ``w`` shaped like the parametrization (None when flagged), the smallest gap
    ``min_p D_p w`` on the pairs, that gap over ``||w||_2``, and the status."""

    w: np.ndarray | None
    margin: float
    direction_margin: float
    status: str
    raw: np.ndarray | None = None  # w with NaN at unvisited entries (warm start)
    n_rows: int = 0  # margin rows or pairs of a plan fit


def fit_reward(
    buffer: Trajectories, pairs: Pairs, gamma: float, visited: np.ndarray, cfg: TweakConfig,
    w0: np.ndarray | None = None,
) -> Fit:
    """Fit r~ on ``pairs`` with ``cfg.loss`` over the visited entries (module docstring).

    ``w0`` (shaped like ``visited``, NaN where not learned yet): the logistic loss starts
    L-BFGS there (gradient descent continued across refits, as Algorithm 1's inner loop).
    Unvisited entries are filled pessimistically (``-B``, or below every learned value
    without a box).  Raises :class:`~rt.tabular.maxmargin.MaxMarginError` on solver failure.
    """
    des = design_matrix(buffer, pairs, gamma, cfg.param)
    if des.D.shape[0] == 0:
        return Fit(None, float("nan"), float("nan"), "no_pairs")
    cols = np.flatnonzero(visited.ravel())
    D = des.D[:, cols]
    B = cfg.box
    if cfg.loss == "lp":
        x, info = solve_max_margin(D, norm="linf", bound=B)
        status = "optimal" if info["separable"] else "not_separable"
    elif cfg.loss == "qp":
        x, info = solve_box_qp(D, bound=B, soft=QP_SOFT_C)
        status = info["status"]
    else:
        x0 = None if w0 is None else np.nan_to_num(w0.ravel()[cols], nan=0.0)
        x, info = solve_logistic(D, w0=x0, maxiter=cfg.logistic_maxiter, bound=B)
        status = "logistic"
    unit = 1.0 if B is None else B  # the gaps in units of the box: finite at any box
    gaps = D @ (x / unit)
    nrm = float(np.linalg.norm(x / unit))
    w = np.empty(visited.size)
    w[cols] = x
    if B is not None:
        low = -B
    else:
        span = float(np.ptp(x)) if x.size else 1.0
        low = (float(x.min()) if x.size else 0.0) - max(span, 1.0)
    w[~visited.ravel()] = low
    raw = np.full(visited.size, np.nan)
    raw[cols] = x
    return Fit(w.reshape(visited.shape), unit * float(gaps.min()),
               float(gaps.min() / nrm) if nrm > 0 else float("nan"), status,
               raw.reshape(visited.shape))


def _optimistic(w: np.ndarray, visited: np.ndarray, B: float | None,
                rng: np.random.Generator) -> np.ndarray:
    """``w`` with unvisited entries set high (``B``, or above every value), seeded jitter."""
    if B is None:
        span = float(np.ptp(w[visited])) if visited.any() else 1.0
        high = (float(w[visited].max()) if visited.any() else 0.0) + max(span, 1.0)
    else:
        high = B
    bonus = high + 1e-3 * max(abs(high), 1e-6) * rng.random(w.shape)  # seeded tie-break
    return np.where(visited, w, bonus)


def _grow(raw: np.ndarray, visited: np.ndarray) -> np.ndarray:
    """``raw`` (NaN where not learned) reshaped to ``visited``'s shape (they match)."""
    return raw.reshape(visited.shape)


def _pairs_with_cuts(
    buffer: Trajectories, cuts: list[tuple[int, int]], cfg: TweakConfig, rng: np.random.Generator
) -> Pairs:
    offsets = "same_start" if cfg.pairs == "same-start" else "all"
    pairs = make_pairs(buffer, offsets=offsets, pairing=cfg.pairing, max_pairs=cfg.max_pairs,
                       rng=rng)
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


def _plan_fit(mdp: MDP, gamma: float, buffer: Trajectories, cfg: TweakConfig,
              cache: tuple[bytes, bytes, Fit] | None, w0: np.ndarray | None
              ) -> tuple[Fit, int, tuple[bytes, bytes, Fit]]:
    """A plan loss's fit (:mod:`rt.tabular.planmargin`): the best trajectory of ``buffer``
    made gamma-optimal, or, when no r~ in the box can (``not_separable``), the next best
    distinct one, up to ``cfg.plan_candidates`` of them (the first candidate's flagged fit is
    kept when none works).  Reused while the best trajectory is unchanged and, after a flagged
    fit, while the candidates are (the same data, the same LPs): returns ``(fit, rows,
    cache)``; ``w`` in the box ``B``, ``margin`` the exact gap (backward induction) times
    ``B``."""
    first = data_plan(buffer, mdp.T, mdp.S)
    if first is None:  # unreachable: the buffer holds at least one trajectory
        raise RuntimeError("the buffer holds no trajectory")
    key = first.key()
    if cache is not None and cache[0] == key and cache[2].status != "optimal":
        # flagged: refit only when the candidates (the best distinct trajectories) changed
        key = b"|".join(p.key() for p in (data_plan(buffer, mdp.T, mdp.S, k)
                                           for k in range(cfg.plan_candidates)) if p is not None)
        if cache[1] == key:
            return cache[2], cache[2].n_rows, cache
    elif cache is not None and cache[0] == key:
        return cache[2], cache[2].n_rows, cache
    B = 1.0 if cfg.box is None else cfg.box
    kept: Fit | None = None
    for rank in range(cfg.plan_candidates):
        plan = first if rank == 0 else data_plan(buffer, mdp.T, mdp.S, rank)
        if plan is None:
            break
        if cfg.loss == "plan-margin":
            pf = fit_plan_margin(mdp, gamma, plan, cfg.param)
        else:
            pf = fit_plan_logistic(mdp, gamma, plan, cfg.param, w0=w0,
                                   maxiter=cfg.logistic_maxiter)
        nrm = float(np.linalg.norm(pf.r))
        fit = Fit(B * pf.r, B * pf.margin, pf.margin / nrm if nrm > 0 else float("nan"),
                  pf.status, pf.r.copy(), pf.n_rows)
        kept = fit if kept is None else kept
        if pf.status == "optimal":
            kept = fit
            break
    if kept is None:  # unreachable: rank 0 always has a plan
        raise RuntimeError("no plan was fitted")
    if kept.status != "optimal":
        key = b"|".join(p.key() for p in (data_plan(buffer, mdp.T, mdp.S, k)
                                           for k in range(cfg.plan_candidates)) if p is not None)
    return kept, kept.n_rows, (first.key(), key, kept)


def _behaviour(mdp: MDP, gamma: float, cfg: TweakConfig, w: np.ndarray | None,
               greedy: np.ndarray, buffer: Trajectories, counts: np.ndarray, unit: float,
               rng: np.random.Generator) -> np.ndarray:
    """(T, S) the behaviour policy of the next iteration (before ``epsilon``):

    ``optimistic``: plan with unvisited entries of r~ high; ``pessimistic`` and ``frontier``
    (whose episodes follow it after their target): the greedy policy; ``count``: plan with
    ``r~ / unit + bonus / sqrt(1 + N(t, s))`` (``r~ = 0`` before the first fit; ``unit`` =
    the box, or ``max |r~|`` without one), the directed scheme.
    """
    T = mdp.T
    if cfg.explore == "count":
        if w is None:
            r = np.zeros((T + 1, mdp.S))
        else:
            r = planner_reward(w, cfg.param, gamma, T)
            scale = unit if cfg.box is not None else max(float(np.abs(r).max()), 1e-300)
            r = r / scale
        return gamma_optimal_policy(mdp, r + cfg.bonus / np.sqrt(1.0 + counts), gamma)
    if w is not None and cfg.explore == "optimistic":
        vis = visited_mask(buffer, cfg.param)
        w_opt = _optimistic(w / unit, vis, None if cfg.box is None else 1.0, rng)
        return gamma_optimal_policy(mdp, planner_reward(w_opt, cfg.param, gamma, T), gamma)
    return greedy


# ---------------------------------------------------------------------------------- Algorithm 1
def reward_tweaking(
    mdp: MDP,
    gamma: float,
    cfg: TweakConfig | None = None,
    *,
    optimal_total: float | None = None,
) -> TweakResult:
    """Run Algorithm 1: learn r~ from ranked sub-trajectories, plan with it at discount gamma.

    Parameters
    ----------
    mdp : the MDP (true reward ``R`` (T, S, A), dynamics ``P`` (S, A, S)); the planner only
        sees r~.
    gamma : the planner's discount in [0, 1] (``theorem2`` needs gamma > 0).  At gamma = 0 a
        stationary or time r~ cannot separate actions (Q~[t, s, a] = r~(s[, t])): the result
        reports that the optimum was not reached (the gamma = 0 Proposition).
    cfg : settings (:class:`TweakConfig`).
    optimal_total : ``v_1^*`` if already known (else computed by exact backward induction);
        used only for reporting and for ``cfg.stop_when_optimal`` (demos), never by the fit.

    Returns
    -------
    TweakResult (same seed, same result).

    Raises
    ------
    ValueError
        For a bad gamma (``theorem2`` at gamma = 0) or config.
    rt.tabular.maxmargin.MaxMarginError
        When a solver fails or returns a status that is neither optimal nor a flag.
    """
    cfg = TweakConfig() if cfg is None else cfg
    g = check_gamma(gamma)
    if cfg.param == "theorem2" and g == 0.0:
        raise ValueError("gamma = 0.0 with param = 'theorem2': r~ = u / gamma^t is undefined")
    T, S, A = mdp.T, mdp.S, mdp.A
    if cfg.param == "theorem2" and cfg.box is not None and (
        np.log10(cfg.box) + T * np.log10(1.0 / g) >= np.log10(np.finfo(float).max)
    ):
        raise ValueError(
            f"bound={cfg.box!r}: theorem2's r~ = u / gamma^t reaches bound * gamma^-T = "
            f"10^{np.log10(cfg.box) + T * np.log10(1.0 / g):.0f} at gamma = {g!r}, T = {T}, "
            "beyond float64; use a smaller bound or another param"
        )
    # The planner, its optimistic variant and the accuracy see r~ in units of the box: the
    # tie tolerances of backward induction are absolute below 1, and a box of 1e-6 turned
    # the learned r~ into ties (positive scaling changes no policy).
    unit = 1.0 if cfg.box is None else cfg.box
    rng = np.random.default_rng(cfg.seed)
    hold_rng = np.random.default_rng([cfg.seed, 1])
    v_star = (backward_induction(mdp, 1.0).value(mdp) if optimal_total is None
              else float(optimal_total))
    r_max = float(max(np.abs(mdp.R).max(), np.abs(mdp.R_T).max(), 1e-300))
    holdout = sample_trajectories(mdp, np.full((T, S, A), 1.0 / A), cfg.n_holdout, hold_rng)
    hold_pairs = make_pairs(holdout)

    plain = backward_induction(mdp, g).policy
    plain_total = policy_value(mdp, plain, 1.0)
    plan_loss = cfg.loss in PLAN_LOSSES
    if plan_loss:
        check_deterministic(mdp, f"loss = {cfg.loss!r}")
    greedy, behaviour = plain.copy(), plain.copy()
    w: np.ndarray | None = None
    r_plan: np.ndarray | None = None
    buffer: Trajectories | None = None
    counts = np.zeros((T + 1, S))
    reach = reachable_times(mdp) if cfg.explore == "frontier" else None
    cuts: list[tuple[int, int]] = []
    n_traj, still, best_before = 0, 0, -np.inf
    last_raw: np.ndarray | None = None
    plan_cache: tuple[bytes, bytes, Fit] | None = None
    log: list[IterationLog] = []
    for it in range(cfg.n_iterations):
        eps = epsilon_at(cfg, it)
        if cfg.explore == "frontier":
            new = None
            for _ in range(cfg.trajectories_per_iteration):
                n_min = np.where(reach, counts, np.inf)
                n_min[0] = np.inf  # the start is where every episode begins
                cand = np.argwhere(n_min == n_min.min())
                t_s = tuple(int(i) for i in cand[rng.integers(len(cand))])
                one = sample_trajectories(
                    mdp, epsilon_greedy(frontier_policy(mdp, t_s, behaviour, rng), A, eps),
                    1, rng)
                counts += visit_counts(one)
                new = one if new is None else new.concat(one)
        else:
            new = sample_trajectories(mdp, epsilon_greedy(behaviour, A, eps),
                                      cfg.trajectories_per_iteration, rng)
            counts += visit_counts(new)
        n_traj += new.K
        buffer = new if buffer is None else buffer.concat(new)
        prev_greedy = greedy.copy()
        fit = Fit(None, float("nan"), float("nan"), "no_pairs", last_raw)
        n_pairs, n_cuts = 0, 0
        for _ in range(cfg.max_cuts + 1):
            visited = visited_mask(buffer, cfg.param)
            if plan_loss:
                fit, n_pairs, plan_cache = _plan_fit(mdp, g, buffer, cfg, plan_cache, fit.raw)
            else:
                pairs = _pairs_with_cuts(buffer, cuts, cfg, rng)
                n_pairs = int((~pairs.tie).sum())
                fit = fit_reward(buffer, pairs, g, visited, cfg,
                                 None if fit.raw is None else _grow(fit.raw, visited))
            if fit.w is None:
                break  # flagged: nothing learned at this refit, keep the previous policy
            w = fit.w
            r_plan = planner_reward(w, cfg.param, g, T)
            greedy = gamma_optimal_policy(mdp, r_plan / unit, g)
            if not cfg.cutting_planes or n_cuts >= cfg.max_cuts:
                break
            found = sample_trajectories(mdp, greedy, 1, rng)
            G0 = buffer.returns()[:, 0]
            same = buffer.states[:, 0] == found.states[0, 0]
            best = int(np.flatnonzero(same)[np.argmax(G0[same])]) if same.any() else -1
            n_traj += 1  # the roll-out is a real episode, and stored like every episode
            counts += visit_counts(found)
            buffer = buffer.concat(found)
            if plan_loss or best < 0 or found.returns()[0, 0] >= G0[best] - RETURN_ATOL:
                break  # not worse (or a plan loss, which takes no pairs): no cut
            cuts.append((best, buffer.K - 1))
            n_cuts += 1
        behaviour = _behaviour(mdp, g, cfg, w, greedy, buffer, counts, unit, rng)
        last_raw = fit.raw
        total = policy_value(mdp, greedy, 1.0)
        acc = (
            ranking_accuracy(holdout, hold_pairs, r_plan / unit, g)
            if r_plan is not None and len(hold_pairs) and (~hold_pairs.tie).any()
            else float("nan")
        )
        best_now = float(buffer.returns()[:, 0].max())
        log.append(
            IterationLog(
                iteration=it,
                n_trajectories=n_traj,
                total=total,
                accuracy=acc,
                margin=fit.margin,
                direction_margin=fit.direction_margin,
                fit_status=fit.status,
                n_pairs=n_pairs,
                n_cuts=n_cuts,
                best_return=best_now,
            )
        )
        if cfg.stop_when_optimal and total >= v_star - RETURN_ATOL:
            break
        unchanged = (np.array_equal(prev_greedy, greedy) and n_cuts == 0
                     and best_now <= best_before + RETURN_ATOL)
        still = still + 1 if unchanged else 0
        best_before = best_now
        if cfg.patience and still >= cfg.patience:
            break
    if buffer is None:  # unreachable: n_iterations >= 1 is validated
        raise RuntimeError("no trajectory was played")
    return TweakResult(
        w=w,
        r_tilde=r_plan,
        policy=greedy,
        log=log,
        buffer=buffer,
        visited=visited_mask(buffer, cfg.param),
        gamma=g,
        plain_total=plain_total,
        optimal_total=float(v_star),
        r_max=r_max,
        config=cfg,
    )
