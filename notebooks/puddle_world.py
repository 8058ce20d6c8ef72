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
# surrogate r~(s, d(s, s0)) at the minimal reaching time, one offline max-margin LP in the
# theorem2 parametrization (the old result), the same panels for the *stationary* r~(s)
# learned by Algorithm 1 beside the constructed one, the study's table, and the total reward
# against gamma.

# %%
import json
from pathlib import Path

import numpy as np

import rt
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
# ## One offline max-margin LP in the theorem2 parametrization (the old result's r~)
#
# 2000 trajectories of a uniform random policy, 3000 same-start pairs, `u = gamma^t r~` with
# `|u| <= 1` and unvisited (t, s) fixed at u = -1 (grey).  The colours show u (linear); the
# titles give the range of `r~ = u / gamma^t`, which is of order `gamma^-T`: this is Theorem
# 2's construction with a learned u, not a reasonable reward.

# %%
lp = figures.puddle_maxmargin_panels()
fig = figures.puddle_heatmap_figure(lp, "LP u", "offline max-margin LP (u = gamma^t r~)")
for p in lp:
    print(f"gamma = {p.gamma:g}: total {p.total}, {p.note}")
    assert float(p.note.split()[2]) > 0
    assert p.total <= v_star + 1e-9
assert float(lp[2].note.split("=")[-1]) > 1e6  # gamma = 0.3: max |r~| ~ 0.3^-T

# %% [markdown]
# ## A stationary r~(s) learned by Algorithm 1 beside Theorem 1's constructed r~
#
# The paper's puddle figure, from learned rewards: Algorithm 1 (`rt.tabular.tweak`, the
# stationary r~(s) of the Remark "tabular", features `sum_{t>=n} gamma^(t-n) 1(s = s_t)`,
# max-margin LP, cutting planes, no early stop at the known optimum) at gamma = 1, 0.5, 0.
# Every claim is re-checked by planning with the learned r~ by exact backward induction.
# At gamma = 0 nothing can be learned (same-start pairs have equal features, and every
# action ties for a state reward): the panel says so.

# %%
runs = figures.puddle_tweak_runs(figures.STATIONARY_GAMMAS)
learned = figures.puddle_tweak_panels(runs)
fig = figures.puddle_learned_vs_constructed_figure(kappa, learned)
for g, res in runs.items():
    exact = (float("nan") if res.r_tilde is None else
             policy_value(mdp, backward_induction(
                 mdp.with_reward(res.r_tilde, reward_kind="time_state"), g).policy, 1.0))
    print(f"gamma = {g:g}: {res.status}, total {res.final_total}, exact re-check {exact}, "
          f"plain agent {res.plain_total}, max|r~|/max|r| = {res.r_scale:.3g}")
    assert res.r_tilde is None or abs(exact - res.final_total) < 1e-9
    assert res.reached_optimum == (res.final_total >= v_star - 1e-9)
assert runs[1.0].reached_optimum and not runs[0.0].reached_optimum
assert runs[1.0].w.shape == (mdp.S,) and runs[1.0].r_scale <= 1 + 1e-9  # bounded, stationary

# %% [markdown]
# ## The tabular study (`rt tabular tweak-study`, cached results)
#
# Fraction of seeds whose gamma-agent with the learned r~ earns v_1^* = -6.5, per
# parametrization and loss (docs/results.md has the full tables and the command).

# %%
# the checkout's docs/ (rt is installed from it, editable), wherever the notebook runs
summary_file = Path(rt.__file__).resolve().parents[1] / "docs/figures/tweak_study_summary.json"
assert summary_file.exists(), f"{summary_file}: run from a checkout (pip install -e .)"
study = json.loads(summary_file.read_text())
rows = [r for r in study if r["world"] == "puddle"]
gam = sorted({r["gamma"] for r in rows})
for key in sorted({(r["param"], r["loss"]) for r in rows}):
    fr = {r["gamma"]: r["frac_reached"] for r in rows if (r["param"], r["loss"]) == key}
    print(f"{key[0]:>10} / {key[1]:<8}", " ".join(
        "  n/a" if fr.get(g) is None else f"{fr[g]:5.1f}" for g in gam))
t2 = [r for r in rows if r["param"] == "theorem2" and r["gamma"] == 0.1]
assert all(r["r_scale_max"] > 1e10 for r in t2)  # theorem2's r~ is ~ gamma^-T
st0 = [r for r in rows if r["param"] == "stationary" and r["gamma"] == 0.0]
assert all(r["frac_reached"] == 0.0 for r in st0)  # nothing can be learned at gamma = 0

# %% [markdown]
# ## Total reward of the gamma-optimal policy, with and without tweaking

# %%
curves, gamma_crit, v1 = figures.puddle_total_reward_data(
    tweak_runs={g: runs[g] for g in (0.5, 1.0)})
ax = plot.plot_total_reward_vs_gamma(curves, gamma_crit=gamma_crit, v_star=v1)
g, v = curves["without tweaking (true r)"]
assert np.all(v[(g > 1e-3) & (g < gamma_crit)] == -11)
# within ~1e-8 of gamma_crit backward induction's tie tolerance (1e-9 relative) sees a tie
assert np.all(np.abs(v[g > gamma_crit + 1e-6] + 6.5) < 1e-9)
g, v = curves[r"Theorem 1 $\tilde r$ (state-only)"]
assert np.all(np.abs(v + 6.5) < 1e-9)  # every gamma in (0, 1]
