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
# # Theory checks (paper, Sec. 3)
#
# 1. The 4-state MDP: gamma_crit = 1/3.
# 2. The gamma = 0 Proposition: no r~ ranks the three trajectories strictly at gamma = 0.
# 3. The simulation-lemma bounds against measured value errors as eps_P grows.

# %%
import numpy as np

from rt.tabular import figures, plot
from rt.tabular.counterexample import strict_order_feasible
from rt.tabular.critical import critical_discount
from rt.tabular.worlds import four_state_mdp

# %% [markdown]
# ## 1. The 4-state MDP (r_a = 0.5, r_b = 0, r_c = 2)

# %%
crit = critical_discount(four_state_mdp())
print("gamma_crit =", crit.gamma_crit, "good set:", [str(i) for i in crit.good])
assert abs(crit.gamma_crit - 1 / 3) < 1e-9 and not crit.gamma_crit_attained
curves, gc, v_star = figures.four_state_data()
ax = plot.plot_total_reward_vs_gamma(curves, gamma_crit=gc, v_star=v_star,
                                     title="4-state MDP, horizon 2")
g, v = curves["without tweaking (true r)"]
assert np.all(v[g < 1 / 3 - 1e-6] == 1.0) and np.all(v[g > 1 / 3 + 1e-6] == 2.0)
assert np.all(curves["Theorem 1 r~ (state-action)"][1] == 2.0)

# %% [markdown]
# ## 2. The gamma = 0 counterexample
#
# The largest margin with `|r~| <= 1` is gamma^2 (the depth where tau_1 and tau_2 split) and
# 0 at gamma = 0, where the strict order is infeasible.

# %%
gs = np.linspace(0.0, 1.0, 11)
m = figures.counterexample_data(gs)
ax = plot.plot_curves(gs, m, xlabel="gamma", ylabel="margin", markers={"LP margin (HiGHS)": "o"},
                      title="gamma = 0 Proposition")
assert np.allclose(m["LP margin (HiGHS)"], gs**2, atol=1e-7)
assert not strict_order_feasible(0.0) and strict_order_feasible(0.1)

# %% [markdown]
# ## 3. Simulation lemma: bounds vs measured errors
#
# Chain N = 8, T = 10 with slip 0.2, Theorem 1's r~ at gamma = 0.9, the policy pi*.  With
# the L1 radius and R~max = the span of r~, both the corrected finite-horizon bound and the
# paper's formula hold; the measured errors grow linearly in eps_P.

# %%
eps = np.logspace(-3, 0, 7)
d = figures.simulation_data(eps, n_draws=10)
ax = plot.plot_curves(eps, {"corrected bound": d["bound"], "paper's bound": d["paper_bound"],
                            "adversarial": d["measured_adversarial"],
                            "random (max)": d["measured_random"]},
                      xlabel="eps_P (L1)", ylabel="value error", logx=True, logy=True,
                      markers={"adversarial": "s", "random (max)": "o"},
                      title="simulation lemma, gamma = 0.9")
for k in ("measured_adversarial", "measured_random"):
    assert np.all(d[k] <= d["bound"] + 1e-12)
assert np.all(d["bound"] <= d["paper_bound"] + 1e-12)
slope = np.polyfit(np.log(eps[:4]), np.log(d["measured_adversarial"][:4]), 1)[0]
print("log-log slope of the adversarial error at small eps:", slope)
assert abs(slope - 1) < 0.05
