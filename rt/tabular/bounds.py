"""Simulation-lemma bounds of Sec. 3.2 (Propositions "simulation" and "simulation at the end").

The paper states, for a policy pi evaluated with a surrogate reward r~ and discount gamma on a
model ``P^`` with ``max_{s,a} |P^(s,a) - P(s,a)| <= eps_P``::

    ||v^pi_{P^} - v^pi_P||_inf <= gamma (1 - gamma^T) R~max / (2 (1 - gamma)^2) * eps_P     (full)
    ... <= gamma^(T-L) * gamma (1 - gamma^L) R~max / (2 (1 - gamma)^2) * eps_P             (end)

with ``R~max = max_s r~(s)`` and no norm given for ``|P^ - P|``.  ``paper_*`` implement the
formulas as printed (their gamma = 1 limit is +inf).  What actually holds (derivation in
``docs/theory.md``; every claim is tested in ``tests/test_bounds.py``):

* the norm must be the L1 norm over next states, ``eps_P >= max_{s,a} ||P^(s,a) - P(s,a)||_1``
  (an entrywise max-norm radius ``eps`` only gives ``||.||_1 <= min(2, 2 floor(S/2) eps)``,
  :func:`l1_radius`);
* ``R~max`` must be the span ``max r~ - min r~`` over all (t, s, a) and the terminal reward
  (``max r~`` and ``max |r~|`` both fail; the paper's proof centres values at
  ``R~max (1 - gamma^T) / (2 (1 - gamma))``, which needs ``0 <= r~ <= R~max``);
* with T transitions (rewards at t = 0..T, the paper's ``sum_{t=0}^T``) the exponent T is
  right, and the finite-horizon recursion gives the tighter, finite-at-gamma-=-1 bound
  (:func:`simulation_bound`)::

      (eps_P W / 2) sum_{k=1}^{T} gamma^k sum_{i=0}^{T-k} gamma^i
        = (eps_P W / 2) gamma (1 - gamma^T - T gamma^T (1 - gamma)) / (1 - gamma)^2
        -> eps_P W T (T + 1) / 4 as gamma -> 1,

  which is at most the paper's bound with ``R~max = W`` (so that one holds too, loosely);
* the end-concentrated version is ``gamma^(T-L)`` times the full bound with horizon L
  (:func:`end_simulation_bound`), for start states (``s`` with ``mu(s) > 0``).

:func:`perturb_kernel` builds ``P^`` at a given radius (seeded random or adversarial) and
:func:`value_deviation` / :func:`simulation_check` measure ``|v^pi_{P^} - v^pi_P|``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rt.tabular.mdp import MDP, RewardKind, check_finite, check_gamma
from rt.tabular.solve import evaluate

Norm = Literal["l1", "max"]
ScaleKind = Literal["span", "max", "max_abs"]
Mode = Literal["random", "adversarial"]


# ----------------------------------------------------------------------------- validation
def _nonneg(name: str, x: float) -> float:
    v = float(x)
    if not (np.isfinite(v) and v >= 0):
        raise ValueError(f"{name} = {x!r}, expected a finite number >= 0")
    return v


def _int_at_least(name: str, x: object, lo: int) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < lo:
        raise ValueError(f"{name} = {x!r}, expected an integer >= {lo}")
    return int(x)


def _geom(g: float, n: np.ndarray) -> np.ndarray:
    """``sum_{i=0}^{n-1} g^i`` for integer arrays ``n >= 0``, stable for g near 0 and 1."""
    n = np.asarray(n, dtype=float)
    if g == 1.0:
        return n
    if g == 0.0:
        return (n > 0).astype(float)
    lg = np.log(g)
    return np.expm1(n * lg) / np.expm1(lg)


# ----------------------------------------------------------------------------- the bounds
def paper_simulation_bound(gamma: float, T: int, R_max: float, eps_P: float) -> float:
    """The Proposition (simulation) as printed: ``gamma (1-gamma^T) R_max eps_P / (2 (1-gamma)^2)``.

    At gamma = 1 the limit is ``+inf`` (0 if ``R_max * eps_P == 0``).  Valid only with the
    L1 norm and ``R_max`` = span (see the module docstring); kept to show where it fails.
    """
    g = check_gamma(gamma)
    T = _int_at_least("T", T, 0)
    R_max = check_finite("R_max", R_max)
    eps = _nonneg("eps_P", eps_P)
    c = R_max * eps
    if g == 1.0:
        return 0.0 if c == 0 or T == 0 else float(np.sign(c)) * np.inf
    return float(g * _geom(g, np.array(T)) * c / (2 * (1 - g)))


def paper_end_bound(gamma: float, T: int, L: int, R_max: float, eps_P: float) -> float:
    """The Proposition (simulation at the end) as printed: ``gamma^(T-L)`` times
    :func:`paper_simulation_bound` with horizon ``L``; ``0 <= L <= T``."""
    T = _int_at_least("T", T, 0)
    L = _int_at_least("L", L, 0)
    if L > T:
        raise ValueError(f"L = {L}, expected 0 <= L <= T = {T}")
    g = check_gamma(gamma)
    b = paper_simulation_bound(g, L, R_max, eps_P)
    return b if b == 0 or not np.isfinite(b) else float(g ** (T - L) * b)


def simulation_bound(gamma: float, T: int, span: float, eps_P: float) -> float:
    """Corrected finite-horizon simulation lemma (``docs/theory.md``, "Simulation lemma").

    ``max_s |v^pi_{P^}(s) - v^pi_P(s)| <= (eps_P span / 2) sum_{k=1}^T gamma^k sum_{i=0}^{T-k}
    gamma^i`` for any policy, where ``eps_P >= max_{s,a} ||P^(s,a) - P(s,a)||_1``, ``span`` is
    ``max r~ - min r~`` over all (t, s, a) and the terminal reward, and T counts transitions.
    Finite for every gamma in [0, 1]; ``eps_P span T (T + 1) / 4`` at gamma = 1.
    """
    g = check_gamma(gamma)
    T = _int_at_least("T", T, 0)
    W = _nonneg("span", span)
    eps = _nonneg("eps_P", eps_P)
    k = np.arange(1, T + 1)
    return float(eps * W / 2 * np.sum(g**k * _geom(g, T - k + 1)))


def end_simulation_bound(gamma: float, T: int, L: int, span: float, eps_P: float) -> float:
    """Corrected end-concentrated bound: ``gamma^(T-L) * simulation_bound(gamma, L, ...)``.

    Holds for start states when ``P^ = P`` on every state reachable before step ``T - L`` and
    ``||P^ - P||_1 <= eps_P`` elsewhere.
    """
    T = _int_at_least("T", T, 0)
    L = _int_at_least("L", L, 0)
    if L > T:
        raise ValueError(f"L = {L}, expected 0 <= L <= T = {T}")
    g = check_gamma(gamma)
    return float(g ** (T - L) * simulation_bound(g, L, span, eps_P))


def l1_radius(eps_P: float, S: int, norm: Norm = "l1") -> float:
    """L1 radius implied by ``max_{s,a} ||P^(s,a) - P(s,a)|| <= eps_P`` in ``norm``.

    ``"l1"``: ``min(eps_P, 2)``; ``"max"`` (entrywise): ``min(2, 2 floor(S / 2) eps_P)`` (a
    zero-sum change with entries in [-eps, eps] has at most ``floor(S/2)`` entries of each
    sign at full size).
    """
    eps = _nonneg("eps_P", eps_P)
    S = _int_at_least("S", S, 1)
    if norm == "l1":
        return min(eps, 2.0)
    if norm == "max":
        return min(2.0, 2 * (S // 2) * eps)
    raise ValueError(f"norm = {norm!r}, expected 'l1' or 'max'")


def reward_scale(R: np.ndarray, R_T: np.ndarray, kind: ScaleKind = "span") -> float:
    """The candidates for the paper's ``R~max`` over ``R`` (T, S, A) and ``R_T`` (S,).

    ``"span"``: ``max - min`` (the correct one); ``"max"``: ``max r~`` (the paper's text);
    ``"max_abs"``: ``max |r~|``.
    """
    vals = np.concatenate([np.ravel(R), np.ravel(R_T)]).astype(float)
    if kind == "span":
        return float(vals.max() - vals.min())
    if kind == "max":
        return float(vals.max())
    if kind == "max_abs":
        return float(np.abs(vals).max())
    raise ValueError(f"kind = {kind!r}, expected 'span', 'max' or 'max_abs'")


def kernel_distance(P_hat: np.ndarray, P: np.ndarray, norm: Norm = "l1") -> float:
    """``max_{s,a} ||P_hat(s,a) - P(s,a)||`` with the L1 norm over ``s'`` or entrywise max."""
    d = np.abs(np.asarray(P_hat, dtype=float) - np.asarray(P, dtype=float))
    if norm == "l1":
        return float(d.sum(axis=2).max())
    if norm == "max":
        return float(d.max())
    raise ValueError(f"norm = {norm!r}, expected 'l1' or 'max'")


# ----------------------------------------------------------------------------- perturbations
def _greedy_fill(caps: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Take ``amount`` (n,) from ``caps`` (n, k) in column order: (n, k) amounts taken."""
    before = np.cumsum(caps, axis=1) - caps
    return np.clip(amount[:, None] - before, 0.0, caps)


def perturb_kernel(
    P: np.ndarray,
    eps_P: float,
    rng: np.random.Generator,
    *,
    norm: Norm = "l1",
    mode: Mode = "random",
    values: np.ndarray | None = None,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """A kernel ``P_hat`` (S, A, S) with ``max_{s,a} ||P_hat(s,a) - P(s,a)|| <= eps_P``.

    Parameters
    ----------
    P : (S, A, S) the true kernel.
    eps_P : radius in ``norm`` (``"l1"`` over next states, or ``"max"`` entrywise).
    rng : numpy Generator (same seed, same kernel).
    mode : ``"random"``: ``P_hat = (1 - lam) P + lam Q`` with ``Q ~ Dirichlet(1)`` per row and
        the largest ``lam <= 1`` inside the radius.  ``"adversarial"``: move mass from the
        next states with the highest ``values`` to those with the lowest: with L1 all of it
        (``eps_P / 2``) to the single worst state; entrywise, up to ``eps_P`` into each of the
        ``floor(S / 2)`` worst states, taken (up to ``eps_P`` each) from the best first.
    values : (S,) next-state values that steer ``"adversarial"`` (required there).
    rows : (S,) bool, the states whose rows may change (default all).
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 3 or P.shape[0] != P.shape[2]:
        raise ValueError(f"P has shape {P.shape}, expected (S, A, S)")
    S, A, _ = P.shape
    eps = _nonneg("eps_P", eps_P)
    if norm not in ("l1", "max"):
        raise ValueError(f"norm = {norm!r}, expected 'l1' or 'max'")
    mask = np.ones(S, dtype=bool) if rows is None else np.asarray(rows)
    if mask.shape != (S,) or mask.dtype != bool:
        raise ValueError(f"rows has shape {mask.shape} and dtype {mask.dtype}, expected (S,) bool")
    flat = P.reshape(S * A, S)
    if mode == "random":
        Q = rng.dirichlet(np.ones(S), size=S * A)
        d = np.abs(Q - flat)
        size = d.sum(axis=1) if norm == "l1" else d.max(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.where(size > 0, np.minimum(1.0, eps / size), 0.0)
        out = (1 - lam)[:, None] * flat + lam[:, None] * Q
    elif mode == "adversarial":
        if values is None:
            raise ValueError(
                "values is None, expected (S,) next-state values for mode='adversarial'"
            )
        v = np.asarray(values, dtype=float)
        if v.shape != (S,) or not np.all(np.isfinite(v)):
            raise ValueError(f"values has shape {v.shape}, expected (S,) = ({S},) finite values")
        order = np.argsort(v, kind="stable")  # worst first
        k = 1 if norm == "l1" else S // 2
        add_idx, rem_idx = order[:k], order[k:][::-1]  # add to the worst, remove from the best
        cap_add = 1.0 - flat[:, add_idx]
        cap_rem = flat[:, rem_idx]
        if norm == "l1":
            budget = np.full(S * A, eps / 2)
        else:
            cap_add = np.minimum(cap_add, eps)
            cap_rem = np.minimum(cap_rem, eps)
            budget = np.full(S * A, np.inf)
        moved = np.minimum(budget, np.minimum(cap_add.sum(axis=1), cap_rem.sum(axis=1)))
        out = flat.copy()
        out[:, add_idx] += _greedy_fill(cap_add, moved)
        out[:, rem_idx] -= _greedy_fill(cap_rem, moved)
        out = np.maximum(out, 0.0)
    else:
        raise ValueError(f"mode = {mode!r}, expected 'random' or 'adversarial'")
    out = out / out.sum(axis=1, keepdims=True)
    out = out.reshape(S, A, S)
    return np.where(mask[:, None, None], out, P)


# ----------------------------------------------------------------------------- measurement
@dataclass(frozen=True)
class Deviation:
    """``|v^pi_{P_hat} - v^pi_P|`` of one policy under a surrogate reward.

    Attributes
    ----------
    per_t : (T + 1,) ``max_s |v_hat_t(s) - v_t(s)|``.
    at_start : ``max_s`` at t = 0 over all states.
    on_support : ``max`` at t = 0 over the start states (``mu(s) > 0``).
    l1 : measured ``max_{s,a} ||P_hat - P||_1``.
    max_entry : measured ``max_{s,a,s'} |P_hat - P|``.
    span : ``max r~ - min r~`` of the reward used.
    P_hat : (S, A, S) the perturbed kernel.
    """

    per_t: np.ndarray
    at_start: float
    on_support: float
    l1: float
    max_entry: float
    span: float
    P_hat: np.ndarray


def value_deviation(mdp: MDP, P_hat: np.ndarray, policy: np.ndarray, gamma: float) -> Deviation:
    """Exact ``|v^pi_{P_hat} - v^pi_P|`` (gamma-discounted, ``mdp``'s reward) for any policy."""
    P = mdp.dense_P()
    P_hat = np.asarray(P_hat, dtype=float)
    if P_hat.shape != P.shape:
        raise ValueError(f"P_hat has shape {P_hat.shape}, expected {P.shape}")
    hat = MDP.create(P_hat, mdp.R, mdp.T, mdp.mu, r_terminal=mdp.R_T,
                     reward_kind="time_state_action")
    diff = np.abs(evaluate(hat, policy, gamma) - evaluate(mdp, policy, gamma))  # (T + 1, S)
    return Deviation(
        per_t=diff.max(axis=1),
        at_start=float(diff[0].max()),
        on_support=float(diff[0][mdp.mu > 0].max()),
        l1=kernel_distance(P_hat, P, "l1"),
        max_entry=kernel_distance(P_hat, P, "max"),
        span=reward_scale(mdp.R, mdp.R_T, "span"),
        P_hat=P_hat,
    )


def simulation_check(
    mdp: MDP,
    policy: np.ndarray,
    gamma: float,
    eps_P: float,
    rng: np.random.Generator,
    *,
    r_tilde: np.ndarray | None = None,
    r_tilde_T: np.ndarray | None = None,
    reward_kind: RewardKind = "auto",
    norm: Norm = "l1",
    mode: Mode = "random",
    rows: np.ndarray | None = None,
) -> Deviation:
    """Perturb ``mdp``'s kernel at radius ``eps_P`` and measure the value deviation of ``policy``.

    Parameters
    ----------
    mdp : the true model ``P``; its reward is used unless ``r_tilde`` is given.
    policy : (T, S) actions or (T, S, A) probabilities.
    gamma : discount in [0, 1].
    eps_P, norm, mode, rows, rng : see :func:`perturb_kernel`; the adversarial direction uses
        ``v^pi_P`` at t = 1 (moving mass toward the worst next state).
    r_tilde, r_tilde_T, reward_kind : a surrogate reward (any shape :class:`MDP` accepts).
    """
    g = check_gamma(gamma)
    if r_tilde is not None:
        mdp = mdp.with_reward(r_tilde, r_terminal=r_tilde_T, reward_kind=reward_kind)
    values = evaluate(mdp, policy, g)[min(1, mdp.T)] if mode == "adversarial" else None
    P_hat = perturb_kernel(mdp.dense_P(), eps_P, rng, norm=norm, mode=mode, values=values,
                           rows=rows)
    return value_deviation(mdp, P_hat, policy, g)


def unroll(mdp: MDP) -> MDP:
    """The time-unrolled MDP: state ``t * S + s`` is ``s`` at step ``t`` (t = 0..T).

    It satisfies the factorization assumption of the end-concentrated Proposition for every L:
    the states of layer t are reachable at step t only.  ``P`` moves layer t to layer t + 1
    (the last layer is absorbing), the reward of ``(t, s)`` is ``R[t, s]`` (stationary in the
    unrolled MDP), ``mu`` lives on layer 0; ``v`` of ``(t, s)`` at step t equals ``v_t(s)``.
    """
    S, A, T = mdp.S, mdp.A, mdp.T
    n = (T + 1) * S
    P = mdp.dense_P()
    big = np.zeros((T + 1, S, A, T + 1, S))
    t = np.arange(T)
    big[t, :, :, t + 1, :] = P[None]
    big[T, np.arange(S), :, T, np.arange(S)] = 1.0
    R = np.concatenate([mdp.R, np.zeros((1, S, A))]).reshape(n, A)
    R_T = np.tile(mdp.R_T, T + 1)
    mu = np.concatenate([mdp.mu, np.zeros(T * S)])
    return MDP.create(big.reshape(n, A, n), R, T, mu, r_terminal=R_T, reward_kind="state_action")


def layers_from(mdp_T: int, S: int, first: int) -> np.ndarray:
    """(``(T + 1) * S``,) bool mask of the unrolled states of layers ``t >= first``."""
    return np.repeat(np.arange(mdp_T + 1) >= first, S)
