"""Surrogate rewards that make a gamma-discounted planner total-reward optimal (paper, Sec. 3.1).

* :func:`kappa_pi_reward` / :func:`kappa_pi_surrogate` -- Theorem 1, eq. (existance), the
  kappa-PI construction, in the paper's state-only form and in a state-action form.
* :func:`inverse_discount_reward` / :func:`inverse_discount_surrogate` -- Theorem 2,
  ``r~(s, t) = r(s) / gamma^t``.
* :func:`scale_reward` -- the (appendix) non-uniqueness Lemma: ``alpha r~`` for ``alpha > 0``.
* :func:`gamma_optimal_policy` -- the policy ``pi~_gamma`` of an agent that plans with a
  time-state surrogate ``r~`` (T + 1, S) and discount gamma (the planning step of Algorithm 1,
  and the arrows of the figures).

Conventions are those of :mod:`rt.tabular.mdp`: the gamma-discounted objective is
``sum_{t<T} gamma^t R[t, s_t, a_t] + gamma^T R_T[s_T]``; ``v*_t`` (T + 1, S) is the optimal value
of the *target* objective (the total reward, ``target_gamma = 1``, unless stated otherwise),
``Q*_t = R[t] + target_gamma * P v*_{t+1}``.

Theorem 1, generalized (see ``docs/theory.md`` for the derivation)
------------------------------------------------------------------
Let ``gamma`` be the planner's discount and ``g2 = target_gamma`` the discount of the objective
whose optimal policies we want (the paper's gamma_2; the total reward is ``g2 = 1``).

* state-action form (any reward ``R[t, s, a]``)::

      r~_t(s, a) = R[t, s, a] + (g2 - gamma) sum_s' P(s' | s, a) v*_{t+1}(s'),   r~_T = R_T.

  Then ``Q~_gamma = Q*_{g2}`` and ``V~_gamma = v*_{g2}`` exactly, for every gamma in [0, 1]
  (gamma = 0 included).

* state-only form (the paper's eq. (existance)); needs a reward that does not depend on the
  action (``R[t, s, a] = r_t(s)``, which is the paper's setting)::

      r~_t(s) = r_t(s) + (g2 - gamma) sum_s' P(s' | s, pi*(t, s)) v*_{t+1}(s'),   r~_T = R_T.

  Then ``V~_gamma = v*_{g2}`` and ``Q~_gamma - V~_gamma = (gamma / g2) (Q*_{g2} - v*_{g2})``:
  for gamma in (0, 1] the gamma-optimal action sets equal the target-optimal ones and the
  action gap shrinks by ``gamma / g2``; at gamma = 0 every action ties.  An action-dependent
  reward cannot be handled by any state-only surrogate in general (two actions with the same
  transitions but different rewards cannot be told apart), so it raises ``ValueError``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from rt.tabular.mdp import MDP, check_gamma
from rt.tabular.solve import backward_induction

Form = Literal["state", "state_action"]

#: Largest allowed ``T * log10(1 / gamma)`` in Theorem 2 (``|r~|`` grows like ``gamma^-T``).
MAX_LOG10_GROWTH = 300.0

#: Tolerance under which ``R[t, s, a]`` counts as independent of ``a`` (state-only form).
ACTION_INDEPENDENCE_ATOL = 1e-12


def _check_state_reward(mdp: MDP) -> None:
    """Raise ``ValueError`` if ``mdp.R[t, s, a]`` depends on ``a``."""
    dev = np.abs(mdp.R - mdp.R[:, :, :1])
    if (dev > ACTION_INDEPENDENCE_ATOL).any():
        t, s, a = (int(i) for i in np.argwhere(dev > ACTION_INDEPENDENCE_ATOL)[0])
        raise ValueError(
            f"R[t={t}, s={s}, a={a}] = {mdp.R[t, s, a]!r} differs from R[t={t}, s={s}, a=0] = "
            f"{mdp.R[t, s, 0]!r}: the state-only form of Theorem 1 needs a reward that does not "
            "depend on the action; use form='state_action'"
        )


def kappa_pi_reward(
    mdp: MDP, gamma: float, form: Form = "state_action", target_gamma: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 1, eq. (existance): the kappa-PI surrogate reward as arrays.

    Parameters
    ----------
    mdp : the MDP with the true reward ``R`` (T, S, A), ``R_T`` (S,).
    gamma : the planner's discount in [0, 1] (0 allowed).
    form : ``"state_action"`` (any reward; ``Q~_gamma = Q*``) or ``"state"`` (the paper's form;
        needs an action-independent reward).
    target_gamma : discount of the objective to recover (the paper's gamma_2); 1 = total reward.
        In [0, 1] for the state-action form, in (0, 1] for the state-only form.

    Returns
    -------
    r_tilde : (T, S, A) for ``form="state_action"``, (T, S) for ``form="state"``.
    r_tilde_T : (S,) terminal surrogate reward, equal to ``R_T``.
    """
    g = check_gamma(gamma)
    g2 = check_gamma(target_gamma, "target_gamma")
    if form not in ("state", "state_action"):
        raise ValueError(f"form = {form!r}, expected 'state' or 'state_action'")
    if form == "state":
        _check_state_reward(mdp)
        if g2 == 0.0:
            raise ValueError(
                "target_gamma = 0.0 with form='state': the state-only form needs "
                "target_gamma in (0, 1] (at 0 every action is target-optimal and V~ != v*)"
            )
    star = backward_induction(mdp, g2)
    # Pv[t, s, a] = sum_s' P(s'|s,a) v*_{t+1}(s'):  (S, A, T) -> (T, S, A)
    Pv = np.moveaxis(mdp.expect(star.V[1:].T), 2, 0)
    if form == "state_action":
        return mdp.R + (g2 - g) * Pv, mdp.R_T.copy()
    Pv_star = np.take_along_axis(Pv, star.policy[:, :, None], axis=2)[:, :, 0]
    return mdp.R[:, :, 0] + (g2 - g) * Pv_star, mdp.R_T.copy()


def kappa_pi_surrogate(
    mdp: MDP, gamma: float, form: Form = "state_action", target_gamma: float = 1.0
) -> MDP:
    """Theorem 1: ``mdp`` with the kappa-PI surrogate reward (see :func:`kappa_pi_reward`)."""
    r, r_T = kappa_pi_reward(mdp, gamma, form, target_gamma)
    kind = "time_state_action" if form == "state_action" else "time_state"
    return mdp.with_reward(r, r_terminal=r_T, reward_kind=kind)


def _check_growth(gamma: float, T: int) -> float:
    g = check_gamma(gamma)
    if g == 0.0:
        raise ValueError(
            "gamma = 0.0: Theorem 2's r~ = r / gamma^t needs gamma in (0, 1] "
            "(the Proposition shows no r~ ranks all trajectories at gamma = 0)"
        )
    growth = T * np.log10(1.0 / g)
    if growth > MAX_LOG10_GROWTH:
        raise ValueError(
            f"gamma = {g!r} and T = {T}: r / gamma^T would scale rewards by 10^{growth:.0f} "
            f"(limit 10^{MAX_LOG10_GROWTH:.0f}); use a larger gamma or a shorter horizon"
        )
    return g


def inverse_discount_reward(mdp: MDP, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 2: ``r~[t] = R[t] / gamma^t`` (T, S, A) and ``r~_T = R_T / gamma^T`` (S,).

    The gamma-discounted r~-utility of every trajectory (and the expected one of every policy,
    from ``t = 0``) equals its total reward, so the order of trajectories is preserved with
    strict inequalities and ties.

    Raises
    ------
    ValueError
        For ``gamma = 0``, and when ``T * log10(1 / gamma) > 300`` (overflow of ``gamma^-T``).
    """
    g = _check_growth(gamma, mdp.T)
    scale = g ** -np.arange(mdp.T + 1, dtype=float)  # (T + 1,)
    return mdp.R * scale[:-1, None, None], mdp.R_T * scale[-1]


def inverse_discount_surrogate(mdp: MDP, gamma: float) -> MDP:
    """Theorem 2: ``mdp`` with reward ``R[t] / gamma^t`` (see :func:`inverse_discount_reward`)."""
    r, r_T = inverse_discount_reward(mdp, gamma)
    return mdp.with_reward(r, r_terminal=r_T, reward_kind="time_state_action")


def scale_reward(mdp: MDP, alpha: float) -> MDP:
    """Non-uniqueness Lemma (appendix): the same MDP with reward ``alpha * R``, ``alpha > 0``.

    Every policy's discounted value scales by ``alpha``; optimal action sets are unchanged.
    """
    a = float(alpha)
    if not (np.isfinite(a) and a > 0):
        raise ValueError(f"alpha = {alpha!r}, expected a finite number > 0")
    return mdp.with_reward(a * mdp.R, r_terminal=a * mdp.R_T, reward_kind="time_state_action")


def gamma_optimal_policy(mdp: MDP, r_tilde: np.ndarray, gamma: float) -> np.ndarray:
    """(T, S) the gamma-optimal policy ``pi~_gamma`` of ``mdp``'s dynamics for the time-state
    surrogate reward ``r_tilde`` (T + 1, S), row ``T`` the terminal reward ``r~_T``.

    This is the policy of "an agent maximizing r~ in the gamma-discounted setting" (Sec. 3),
    the planning step of Algorithm 1 (``pi <- argmax`` of the r~-value with discount gamma),
    computed exactly by backward induction with its greedy tie rule (smallest action index).
    Its true total reward is ``policy_value(mdp, pi, 1.0)``.
    """
    sur = mdp.with_reward(r_tilde, reward_kind="time_state")
    return backward_induction(sur, gamma).policy
