"""The plotting functions draw what they claim (rt.tabular.plot) and the figure CLI writes
every PNG (rt tabular figures)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rt.tabular import plot  # noqa: E402
from rt.tabular.critical import critical_discount  # noqa: E402
from rt.tabular.surrogate import kappa_pi_reward  # noqa: E402
from rt.tabular.worlds import (  # noqa: E402
    GRID_MOVES,
    GridSpec,
    four_state_mdp,
    grid_world,
    paper_puddle_grid,
    puddle_world,
)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _quiver(ax, gid):
    found = [c for c in ax.collections if c.get_gid() == gid]
    assert len(found) == 1
    return found[0]


def _expected_myopic(grid: GridSpec, r_full: np.ndarray) -> dict[tuple[int, int], tuple]:
    """Brute-force oracle: for each non-goal cell, walk the four moves by hand (walls stop
    the move) and pick the one whose next cell has the largest r~ at t = d(s) + 1."""
    T = r_full.shape[0] - 1
    out = {}
    for y in range(grid.height):
        for x in range(grid.width):
            if (x, y) in grid.goal:
                continue
            t = min(abs(x - grid.start[0]) + abs(y - grid.start[1]), T - 1)
            best, best_val = None, -np.inf
            for dx, dy in [(0, 1), (0, -1), (-1, 0), (1, 0)]:  # up, down, left, right
                nx = min(max(x + dx, 0), grid.width - 1)
                ny = min(max(y + dy, 0), grid.height - 1)
                val = r_full[t + 1, ny * grid.width + nx]
                if val > best_val:
                    best, best_val = (dx, dy), val
            out[(x, y)] = best
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heatmap_image_is_r_at_minimal_reaching_time(seed):
    grid = GridSpec(5, 4, (1, 0), ((4, 2), (4, 3)), ((2, 1), (2, 2)))
    mdp = grid_world(grid, T=6)
    r_full = np.random.default_rng(seed).normal(size=(mdp.T + 1, mdp.S))
    ax = plot.plot_surrogate_heatmap(grid, mdp, r_full, gamma=0.5)
    img = np.asarray(ax.images[0].get_array())
    assert img.shape == (grid.height, grid.width)
    for y in range(grid.height):
        for x in range(grid.width):
            t = min(abs(x - 1) + abs(y - 0), mdp.T)
            assert img[y, x] == r_full[t, y * grid.width + x]
    assert ax.images[0].origin == "lower"
    assert r"$\gamma$ = 0.5" in ax.get_title()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_myopic_arrows_point_to_the_larger_neighbour(seed):
    grid = GridSpec(5, 4, (1, 0), ((4, 2), (4, 3)), ((2, 1), (2, 2)))
    mdp = grid_world(grid, T=6)
    r_full = np.random.default_rng(seed).normal(size=(mdp.T + 1, mdp.S))
    q = _quiver(plot.plot_surrogate_heatmap(grid, mdp, r_full), "myopic")
    expected = _expected_myopic(grid, r_full)
    got = {(int(x), int(y)): (u, v) for (x, y), u, v in zip(q.get_offsets(), q.U, q.V,
                                                           strict=True)}
    assert got.keys() == expected.keys()  # no arrow on goal cells
    for cell, move in expected.items():
        assert got[cell] == move, cell


def test_puddle_gamma0_arrows_are_the_optimal_path():
    """Theorem 1 at gamma = 0: r~_t = v*_t, so the arrows from the start trace a path of total
    -6.5 (up, then right through the puddle row y = 1)."""
    mdp, grid = puddle_world(), paper_puddle_grid()
    r, r_T = kappa_pi_reward(mdp, 0.0, form="state")
    q = _quiver(plot.plot_surrogate_heatmap(grid, mdp, r, r_tilde_T=r_T), "myopic")
    arrows = {(int(x), int(y)): (int(u), int(v)) for (x, y), u, v in
              zip(q.get_offsets(), q.U, q.V, strict=True)}
    cell, total, path = grid.start, -1.0, [grid.start]
    while cell not in grid.goal:
        dx, dy = arrows[cell]
        cell = (cell[0] + dx, cell[1] + dy)
        path.append(cell)
        total += 0.0 if cell in grid.goal else (-0.5 if cell in grid.puddle else -1.0)
    assert total == -6.5
    assert path[1] == (0, 1) and (2, 1) in path


def test_policy_arrows_follow_the_policy_at_the_reaching_time():
    grid = paper_puddle_grid()
    mdp = puddle_world()
    rng = np.random.default_rng(3)
    r_full = rng.normal(size=(mdp.T + 1, mdp.S))
    policy = rng.integers(0, 4, size=(mdp.T, mdp.S))
    q = _quiver(plot.plot_surrogate_heatmap(grid, mdp, r_full, policy=policy), "policy")
    d = grid.distance_from_start()
    for (x, y), u, v in zip(q.get_offsets(), q.U, q.V, strict=True):
        s = grid.state_of(int(x), int(y))
        assert (u, v) == tuple(GRID_MOVES[policy[min(d[s], mdp.T - 1), s]])


@pytest.mark.parametrize("scale", ["linear", "symlog"])
def test_colour_norm_is_diverging_and_centred_at_zero(scale):
    mdp, grid = puddle_world(), paper_puddle_grid()
    r, r_T = kappa_pi_reward(mdp, 0.5, form="state")  # all <= 0
    ax = plot.plot_surrogate_heatmap(grid, mdp, r, r_tilde_T=r_T, scale=scale)
    norm = ax.images[0].norm
    assert norm(0.0) == pytest.approx(0.5)
    assert norm(norm.vmin) == pytest.approx(0.0) and norm(norm.vmax) == pytest.approx(1.0)
    assert norm.vmin == -norm.vmax
    img = np.asarray(ax.images[0].get_array())
    assert norm.vmin <= img.min() and img.max() <= norm.vmax
    cmap = ax.images[0].get_cmap()
    assert cmap.name.startswith(plot.REWARD_CMAP)
    lo, mid, hi = cmap(0.0), cmap(0.5), cmap(1.0)
    assert lo[0] > lo[2] and hi[2] > hi[0]  # red for negative, blue for positive
    assert min(mid[:3]) > 0.9  # white at 0


def test_hidden_entries_are_masked():
    mdp, grid = puddle_world(), paper_puddle_grid()
    r_full = np.random.default_rng(0).normal(size=(mdp.T + 1, mdp.S))
    hide = np.zeros_like(r_full, dtype=bool)
    s = grid.state_of(3, 5)
    hide[grid.distance_from_start()[s], s] = True
    hide[0, grid.state_of(6, 6)] = True  # not at its reaching time: still shown
    ax = plot.plot_surrogate_heatmap(grid, mdp, r_full, hide=hide)
    mask = np.ma.getmaskarray(ax.images[0].get_array())
    assert mask.sum() == 1 and mask[5, 3]
    assert "not visited (not learned)" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_bad_inputs_raise_value_error():
    mdp, grid = puddle_world(), paper_puddle_grid()
    with pytest.raises(ValueError, match="r_tilde has shape"):
        plot.plot_surrogate_heatmap(grid, mdp, np.zeros((3, mdp.S)))
    with pytest.raises(ValueError, match="r_tilde_T"):
        plot.plot_surrogate_heatmap(grid, mdp, np.zeros((mdp.T, mdp.S)))
    with pytest.raises(ValueError, match="policy has shape"):
        plot.plot_surrogate_heatmap(grid, mdp, np.zeros((mdp.T + 1, mdp.S)),
                                    policy=np.zeros((2, 2), int))
    with pytest.raises(ValueError, match="scale"):
        plot.plot_surrogate_heatmap(grid, mdp, np.zeros((mdp.T + 1, mdp.S)), scale="log")
    with pytest.raises(ValueError, match="expected S = 16"):
        plot.plot_surrogate_heatmap(GridSpec(4, 4, (0, 0), ((3, 3),)), mdp,
                                    np.zeros((mdp.T + 1, mdp.S)))
    with pytest.raises(ValueError, match="gammas"):
        plot.total_reward_curve(four_state_mdp(), np.array([0.5, 1.5]))


def test_total_reward_curve_matches_the_closed_form_and_gamma_crit_line():
    """4-state MDP: left earns (1 + gamma) 0.5, right 0 + 2 gamma; the total is 1 (left) for
    gamma < 1/3 and 2 (right) above; the dashed line sits at gamma_crit = 1/3."""
    mdp = four_state_mdp()
    crit = critical_discount(mdp)
    g, v = plot.total_reward_curve(mdp, np.linspace(0, 1, 31), breakpoints=crit.breakpoints)
    assert np.any(np.abs(g - 1 / 3) < 1e-12)  # the exact breakpoint is on the curve
    away = np.abs(g - 1 / 3) > 1e-6
    expected = np.where(0.5 * (1 + g) > 2 * g, 1.0, 2.0)
    assert np.array_equal(v[away], expected[away])
    ax = plot.plot_total_reward_vs_gamma({"plain": (g, v)}, gamma_crit=crit.gamma_crit,
                                         v_star=crit.v_star)
    (vline,) = [ln for ln in ax.lines if ln.get_gid() == "gamma_crit"]
    assert np.allclose(vline.get_xdata(), 1 / 3)
    (hline,) = [ln for ln in ax.lines if ln.get_gid() == "v_star"]
    assert np.allclose(hline.get_ydata(), 2.0)
    assert np.array_equal(ax.lines[0].get_xdata(), g)
    assert np.array_equal(ax.lines[0].get_ydata(), v)
    assert "gamma" in ax.get_xlabel()


def test_total_reward_curve_with_a_planner_surrogate():
    """Planning with Theorem 1's r~ gives the optimal total 2 at every gamma (incl. 0)."""
    from rt.tabular.surrogate import kappa_pi_surrogate

    mdp = four_state_mdp()
    g, v = plot.total_reward_curve(mdp, np.linspace(0, 1, 11),
                                   planner=lambda x: kappa_pi_surrogate(mdp, x))
    assert np.array_equal(v, np.full(11, 2.0))


def test_chain_plot_shows_r_over_state_and_time():
    r_full = np.arange(12.0).reshape(4, 3) - 5
    ax = plot.plot_chain_surrogate(r_full, gamma=0.3)
    im = ax.images[0]
    assert np.array_equal(np.asarray(im.get_array()), r_full)
    assert im.origin == "lower" and im.norm(0.0) == pytest.approx(0.5)
    assert ax.get_xlabel() == "state" and ax.get_ylabel() == "time t"
    assert "0.3" in ax.get_title()
    r_T = np.array([1.0, 2.0, 3.0])
    im2 = plot.plot_chain_surrogate(r_full, r_tilde_T=r_T).images[0]
    assert np.array_equal(np.asarray(im2.get_array())[-1], r_T)


@pytest.mark.slow
def test_figures_cli_writes_every_png(tmp_path, capsys):
    from rt.cli import main
    from rt.tabular.figures import FIGURES

    assert main(["tabular", "figures", "--out", str(tmp_path), "--format", "png"]) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FIGURES)
    for name in FIGURES:
        assert str(tmp_path / name) in printed
        img = plt.imread(tmp_path / name)
        assert img.shape[0] > 300 and img.shape[1] > 400
        assert img[..., :3].std() > 0.05  # not a blank canvas


def test_kappa_pi_panels_plan_with_the_one_gamma_optimal_policy():
    """Theorem 1's state-only r~ panels: for gamma > 0 the gamma-agent planning with r~ is
    total-optimal (-6.5); at gamma = 0 every action ties and no policy is drawn."""
    from rt.tabular.figures import puddle_kappa_pi_panels
    from rt.tabular.solve import policy_value
    from rt.tabular.surrogate import gamma_optimal_policy

    mdp = puddle_world()
    panels = puddle_kappa_pi_panels()
    assert [p.gamma for p in panels] == [1.0, 0.5, 0.0]
    for p in panels[:2]:
        np.testing.assert_array_equal(p.policy, gamma_optimal_policy(mdp, p.r_full, p.gamma))
        assert p.total == policy_value(mdp, p.policy, 1.0) == -6.5
    assert panels[2].policy is None and np.isnan(panels[2].total)


def test_learned_stationary_beside_constructed_figure():
    """The paper's puddle figure from learned rewards: top Theorem 1's r~, bottom Algorithm 1's
    stationary r~(s) (shown as r~(s) itself: the image equals w on the grid); gamma = 0 cannot
    separate anything: its title carries the flag (all grey when nothing was learned).
    Paper notation in the titles."""
    from rt.tabular.figures import (
        puddle_kappa_pi_panels,
        puddle_learned_vs_constructed_figure,
        puddle_tweak_panels,
        puddle_tweak_runs,
    )
    from rt.tabular.tweak import TweakConfig

    cfg = TweakConfig(n_iterations=2, trajectories_per_iteration=5, max_cuts=1, n_holdout=10)
    runs = puddle_tweak_runs((1.0, 0.0), cfg)
    grid = paper_puddle_grid()
    fig = puddle_learned_vs_constructed_figure(puddle_kappa_pi_panels((1.0, 0.0)),
                                               puddle_tweak_panels(runs))
    axes = [ax for ax in fig.axes if ax.images]
    assert len(axes) == 4
    img = np.ma.asarray(axes[2].images[0].get_array())
    w = runs[1.0].w
    shown = ~np.ma.getmaskarray(img)
    np.testing.assert_allclose(img[shown], grid.to_grid(w)[shown])
    t0 = axes[3].get_title()  # gamma = 0: flagged, never shown as a success
    assert not runs[0.0].reached_optimum
    assert ("nothing learned" in t0 and np.ma.getmaskarray(
        np.ma.asarray(axes[3].images[0].get_array())).all()) or (
        "NOT optimal" in t0 and ("not_separable" in t0 or "no_pairs" in t0))
    assert r"$\tilde r" in axes[0].get_title() and r"$\gamma$" in axes[2].get_title()
    plt.close(fig)


def test_study_figure_uses_a_linear_zero_to_one_scale():
    from rt.tabular.figures import study_figure

    summary = {("chain", "stationary", "lp", 0.5): dict(undefined=False, frac_reached=0.4),
               ("chain", "theorem2", "lp", 0.0): dict(undefined=True, frac_reached=np.nan)}
    fig = study_figure(summary, ["chain"], [0.0, 0.5], ["stationary", "theorem2"], ["lp"])
    ax = fig.axes[0]
    im = ax.images[0]
    assert (im.norm.vmin, im.norm.vmax) == (0.0, 1.0) and type(im.norm).__name__ == "Normalize"
    M = np.ma.asarray(im.get_array())
    assert M[0, 1] == pytest.approx(0.4) and np.ma.getmaskarray(M)[1, 0]
    texts = {t.get_text() for t in ax.texts}
    assert {"0.4", "n/a"} <= texts
    plt.close(fig)
