# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The chain MDP (paper, Sec. 3 figure, right)
#
# Reach S_N as fast as possible: -1 per step until S_N (`make_world("chain")`).  Theorem 1's r~
# turns the flat -1 reward into a gradient toward S_N as gamma falls; at gamma = 0 it is Q*.
# The paper's alternative, the sparse reward (1 on reaching S_N), is a solution for every
# gamma in (0, 1) but gives the gamma-agent a signal that fades like gamma^(N-2).

# %%
import matplotlib.pyplot as plt
import numpy as np

from rt.tabular import figures, plot
from rt.tabular.solve import backward_induction
from rt.tabular.surrogate import kappa_pi_surrogate
from rt.tabular.worlds import make_world

chain = make_world("chain")  # the registry's chain: N = 10, T = 2 N = 20
fig, axes = plt.subplots(1, 3, figsize=(13, 4), layout="constrained")
for ax, g in zip(axes, (1.0, 0.5, 0.0), strict=True):
    plot.plot_chain_surrogate(figures.chain_surrogate_forward(chain, g), gamma=g, ax=ax)

# %% [markdown]
# Theorem 1 (state-action form): the gamma-agent's Q~ equals Q* for every gamma, 0 included;
# at gamma = 0, r~ = Q*.

# %%
star = backward_induction(chain, 1.0)
for g in (0.0, 0.3, 0.7, 1.0):
    sol = backward_induction(kappa_pi_surrogate(chain, g), g)
    assert np.allclose(sol.Q, star.Q)
r0 = figures.chain_surrogate_forward(chain, 0.0)
assert np.allclose(r0[:-1], star.Q[:, :, 0])
print("v_1^* =", star.value(chain))
assert star.value(chain) == -(chain.S - 1)

# %% [markdown]
# ## The trade-off between gamma and the difficulty of learning r~
#
# Left: the action gap at S_1 that the gamma-agent sees with the sparse reward (learning the
# policy gets hard as gamma falls) and with Theorem 1's r~ (constant, but r~ must be built at
# every state).  Right: the max-margin LP margin with `|r~| <= 1` over ranked sub-trajectories
# of 300 random trajectories shrinks as gamma falls (learning r~ gets harder), while the
# effective horizon 1 / (1 - gamma) grows with gamma.

# %%
gs = np.linspace(0.1, 1.0, 10)
d = figures.chain_tradeoff_data(gs)
fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
plot.plot_curves(gs, {"sparse r": d["gap_sparse"], "Theorem 1 r~": d["gap_kappa"]},
                 xlabel="gamma", ylabel="action gap at S_1, t = 0", logy=True, ax=a1,
                 title="learning the policy")
plot.plot_curves(gs, {"LP margin, |r~| <= 1": d["margin_r"]}, xlabel="gamma",
                 ylabel="margin", ax=a2, title="learning r~")
print(dict(zip(np.round(gs, 2).tolist(), np.round(d["margin_r"], 5).tolist(), strict=True)))
# N = 6, T = 8: forward reaches S_6 after 5 moves, back wastes one: gamma^4 - gamma^5
assert np.allclose(d["gap_sparse"][:-1], gs[:-1] ** 4 * (1 - gs[:-1]))
assert np.allclose(d["gap_kappa"], 1.0)
assert np.all(np.diff(d["margin_r"]) >= -1e-9)  # the margin grows with gamma
assert d["margin_r"][0] < 1e-2 < 1.0 < d["margin_r"][-1]
