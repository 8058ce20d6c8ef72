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
# # Puddle world (paper, Sec. 5.1)
#
# The 8 x 8 geometry of `rt.tabular.worlds.puddle_world()` reproduces the paper's numbers:
# optimal total reward -6.5, and below gamma_crit ~ 0.7 the gamma-optimal agent stays in the
# puddle and gets -11.  We draw the paper's three-panel figure of the Theorem 1 (kappa-PI)
# surrogate r~(s, d(s, s0)) at the minimal reaching time, the same panels for the r~ learned
# by one offline max-margin LP and by Algorithm 1, and the total reward against gamma.

# %%
import numpy as np

from rt.tabular import figures, plot
from rt.tabular.critical import critical_discount
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.worlds import paper_puddle_grid, puddle_world

mdp, grid = puddle_world(), paper_puddle_grid()
v_star = backward_induction(mdp, 1.0).value(mdp)
crit = critical_discount(mdp)
plain = {g: policy_value(mdp, backward_induction(mdp, g).policy, 1.0) for g in (0.5, 0.7, 0.72)}
print(f"v_1^* = {v_star}, gamma_crit = {crit.gamma_crit:.6f}")
print("plain gamma-agent totals:", plain)
assert abs(v_star + 6.5) < 1e-9
assert 0.70 < crit.gamma_crit < 0.72
assert abs(plain[0.5] + 11) < 1e-9 and abs(plain[0.7] + 11) < 1e-9
assert abs(plain[0.72] + 6.5) < 1e-9

# %% [markdown]
# ## Theorem 1 (kappa-PI) surrogate: gamma = 1, 0.5 (< gamma_crit) and 0
#
# Black arrows: the myopic agent (the direction of the largest neighbouring r~ one step later,
# the "gradient" of r~).  Gold arrows: the gamma-optimal policy for r~ (not drawn at
# gamma = 0, where every action ties for the state-only r~).

# %%
kappa = figures.puddle_kappa_pi_panels()
fig = figures.puddle_heatmap_figure(kappa, "kappa-PI r~", "Theorem 1 surrogate, puddle world")
for p in kappa:
    print(f"gamma = {p.gamma:g}: total of the gamma-optimal policy for r~ = {p.total}")
for p in kappa[:2]:
    assert abs(p.total + 6.5) < 1e-9  # r~ makes the gamma-agent total-optimal

# %% [markdown]
# At gamma = 0 the state-only r~_t equals v*_t, so following the black arrows at every time
# step is a total-optimal policy: the myopic agent solves the task.

# %%
g0 = kappa[2]
myopic = np.stack([plot.myopic_actions(mdp, g0.r_full, np.full(mdp.S, t)) for t in range(mdp.T)])
myopic_total = policy_value(mdp, myopic, 1.0)
print("myopic agent on the gamma = 0 r~:", myopic_total)
assert abs(myopic_total + 6.5) < 1e-9
assert np.allclose(g0.r_full, backward_induction(mdp, 1.0).V)  # r~_t = v*_t at gamma = 0

# %% [markdown]
# ## r~ learned by one offline max-margin LP
#
# 2000 trajectories of a uniform random policy, 3000 same-start pairs, `u = gamma^t r~` with
# `|u| <= 1` and unvisited (t, s) fixed at u = -1 (grey).  One LP without cutting planes does
# not recover the optimal policy; the margin is positive (the pairs are separable).

# %%
lp = figures.puddle_maxmargin_panels()
fig = figures.puddle_heatmap_figure(lp, "max-margin LP r~", "offline max-margin LP", "symlog")
for p in lp:
    print(f"gamma = {p.gamma:g}: total {p.total}, {p.note}")
    assert float(p.note.split()[2]) > 0
    assert p.total <= v_star + 1e-9

# %% [markdown]
# ## r~ learned by Algorithm 1 (reward tweaking with cutting planes)

# %%
runs = figures.puddle_tweak_runs(figures.LEARNED_GAMMAS)
tweak = figures.puddle_tweak_panels(runs)
fig = figures.puddle_heatmap_figure(tweak, "Algorithm 1 r~", "Algorithm 1", "symlog")
for p in tweak:
    print(f"gamma = {p.gamma:g}: total {p.total} after {p.note}; plain agent "
          f"{runs[p.gamma].plain_total}")
    assert abs(p.total + 6.5) < 1e-9

# %% [markdown]
# ## Total reward of the gamma-optimal policy, with and without tweaking

# %%
curves, gamma_crit, v1 = figures.puddle_total_reward_data(tweak_runs=runs)
ax = plot.plot_total_reward_vs_gamma(curves, gamma_crit=gamma_crit, v_star=v1)
g, v = curves["without tweaking (true r)"]
assert np.all(v[(g > 1e-3) & (g < gamma_crit)] == -11)
# within ~1e-8 of gamma_crit backward induction's tie tolerance (1e-9 relative) sees a tie
assert np.all(np.abs(v[g > gamma_crit + 1e-6] + 6.5) < 1e-9)
g, v = curves["Theorem 1 r~ (state-only)"]
assert np.all(np.abs(v + 6.5) < 1e-9)  # every gamma in (0, 1]
