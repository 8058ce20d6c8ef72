"""The tabular study of Algorithm 1 (rt.tabular.tweak_study, ``rt tabular tweak-study``)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rt.cli import main
from rt.tabular import tweak_study as ts
from rt.tabular.maxmargin import MaxMarginError
from rt.tabular.solve import backward_induction, policy_value
from rt.tabular.surrogate import gamma_optimal_policy, kappa_pi_reward
from rt.tabular.tweak import TweakConfig, TweakResult

TINY = TweakConfig(n_iterations=2, trajectories_per_iteration=5, max_cuts=1, n_holdout=10,
                   max_pairs=500)


def test_kappa_reference_is_theorem_1_and_makes_the_gamma_agent_optimal():
    mdp = ts.study_world("puddle")
    r, r_T = kappa_pi_reward(mdp, 0.5, form="state")
    ref = ts.kappa_reference(mdp, 0.5)
    np.testing.assert_array_equal(ref, np.vstack([r, r_T[None]]))
    pol = gamma_optimal_policy(mdp, ref, 0.5)
    assert policy_value(mdp, pol, 1.0) == pytest.approx(-6.5)
    chain = ts.study_world("chain")  # action-dependent reward: state-action form at pi*
    ref_c = ts.kappa_reference(chain, 0.5)
    assert ref_c.shape == (chain.T + 1, chain.S)
    assert backward_induction(chain, 1.0).value(chain) == 19.0


def test_kappa_correlation_is_one_for_the_kappa_reward_itself():
    mdp = ts.study_world("puddle")
    from rt.tabular.tweak import reward_tweaking

    res = reward_tweaking(mdp, 0.5, TINY)
    ref = ts.kappa_reference(mdp, 0.5)
    fake = dataclasses.replace(res, r_tilde=2.0 * ref + 3.0)  # a positive affine map
    assert ts.kappa_correlation(fake, mdp) == pytest.approx(1.0)
    fake = dataclasses.replace(res, r_tilde=-ref)
    assert ts.kappa_correlation(fake, mdp) == pytest.approx(-1.0)
    assert np.isnan(ts.kappa_correlation(dataclasses.replace(res, r_tilde=None), mdp))
    assert isinstance(res, TweakResult)


def test_grid_is_cached_resumable_and_summarized(tmp_path):
    kw = dict(worlds=["chain"], gammas=[0.0, 0.5], params=["stationary", "theorem2"],
              losses=["lp"], seeds=[0, 1], base=TINY, progress=False)
    recs = ts.run_grid(tmp_path, **kw)
    assert len(recs) == 8 and len(list((tmp_path / "runs").iterdir())) == 8
    undefined = [r for r in recs if r["param"] == "theorem2" and r["gamma"] == 0.0]
    assert {r["status"] for r in undefined} == {"undefined"}
    for r in recs:
        if r["status"] != "undefined":  # the recorded claim matches the recorded totals
            assert r["reached"] == (r["final_total"] >= r["optimal_total"] - 1e-9)
            assert r["optimal_total"] == 19.0 and r["pairs"] == "same-start"
    # resumable: a second call reads the cache (a changed file is returned as is)
    f = ts.cell_path(tmp_path, "chain", "stationary", "lp", 0.5, 0)
    rec = json.loads(f.read_text())
    rec["marker"] = 1
    f.write_text(json.dumps(rec))
    again = ts.run_grid(tmp_path, **kw)
    assert [r.get("marker") for r in again].count(1) == 1
    # other settings in the same folder: refused, not mixed
    with pytest.raises(ValueError, match="other settings"):
        ts.run_grid(tmp_path, **{**kw, "base": dataclasses.replace(TINY, epsilon=0.3)})
    summ = ts.summarize(again)
    s = summ[("chain", "stationary", "lp", 0.5)]
    expect = np.mean([r["reached"] for r in again
                      if (r["param"], r["gamma"]) == ("stationary", 0.5)])
    assert s["n"] == 2 and s["frac_reached"] == expect
    assert summ[("chain", "theorem2", "lp", 0.0)]["undefined"]
    table = ts.markdown_tables(summ, ["chain"], [0.0, 0.5], ["stationary", "theorem2"], ["lp"])
    assert "| theorem2 / lp | n/a |" in table
    rows = [ln for ln in table.splitlines() if ln.startswith("| stationary") or
            ln.startswith("| theorem2")]
    assert len(rows) == 14 and all(ln.endswith("| 2 |") for ln in rows)  # 7 tables x 2 rows


def test_solver_failure_is_recorded_not_presented_as_learned(monkeypatch):
    def boom(*a, **k):
        raise MaxMarginError("solver HIGHS returned status 'user_limit' (no optimal solution)")

    monkeypatch.setattr("rt.tabular.tweak_study.reward_tweaking", boom)
    rec = ts.run_record("chain", "stationary", "lp", 0.5, 0, TINY)
    assert rec["status"] == "solver_error" and rec["reached"] is False
    assert "user_limit" in rec["error"]


def test_bad_input_names_the_field(tmp_path):
    with pytest.raises(ValueError, match="world = 'moon'"):
        ts.study_world("moon")
    with pytest.raises(ValueError, match="losses contains 'svm'"):
        ts.run_grid(tmp_path, ["chain"], [0.5], ["stationary"], ["svm"], [0], TINY,
                    progress=False)
    from rt.tabular.commands import tweak_study as command

    with pytest.raises(ValueError, match="n_seeds = 0"):
        command.Config(n_seeds=0)
    with pytest.raises(ValueError, match="gammas contains 1.0"):
        command.Config(gammas=(0.5, 1.0))
    assert not command.Config().tweak.stop_when_optimal  # the study never stops at v*


def test_cli_writes_table_summary_and_figure(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["tabular", "tweak-study", "--worlds", "chain", "--gammas", "0.5", "--params",
            "stationary", "--losses", "lp", "--n-seeds", "1", "--n-iterations", "2",
            "--trajectories-per-iteration", "5", "--out", str(out), "--format", "svg"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "pairs = same-start" in printed and "stop_when_optimal = False" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert [(r["world"], r["param"], r["gamma"]) for r in summary] == [("chain", "stationary",
                                                                         0.5)]
    assert (out / "tweak_study.svg").read_text().lstrip().startswith("<?xml")
    assert "| stationary / lp |" in (out / "table.md").read_text()


def test_summarize_only_reads_the_cache_and_runs_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "s"
    ts.run_grid(out, ["chain"], [0.5], ["stationary"], ["lp"], [0, 3], TINY, progress=False)
    monkeypatch.setattr("rt.tabular.tweak_study.reward_tweaking",
                        lambda *a, **k: pytest.fail("summarize-only must not run anything"))
    recs = ts.load_cached(out, ["chain"], [0.5], ["stationary"], ["lp"], TINY)
    assert [r["seed"] for r in recs] == [0, 3]
    with pytest.raises(ValueError, match="other settings"):
        ts.load_cached(out, ["chain"], [0.5], ["stationary"], ["lp"],
                       dataclasses.replace(TINY, epsilon=0.3))
    with pytest.raises(ValueError, match="holds no study runs"):
        ts.load_cached(tmp_path / "empty", ["chain"], [0.5], ["stationary"], ["lp"], TINY)


# ------------------------------------------------- issue 30: plan losses, random MDPs
PLAN = dataclasses.replace(TINY, loss="plan-margin", explore="frontier", patience=0)


def test_records_carry_the_existence_answer_and_why_a_seed_failed():
    rec = ts.run_record("chain", "stationary", "plan-margin", 0.5, 0, PLAN)
    assert rec["exists"] is False and rec["exists_margin"] == 0.0  # no stationary r~ on it
    assert rec["reached"] is False and "optimum_in_data" in rec
    rec = ts.run_record("chain", "time", "plan-margin", 0.5, 0, PLAN)
    assert rec["exists"] is True and rec["exists_margin"] > 0
    assert ts.run_record("puddle", "theorem2", "plan-margin", 0.5, 0, PLAN)["status"] == \
        "undefined"


def test_grid_gamma_crit_brackets_the_exact_one():
    """Puddle world: exact gamma_crit = 0.7113; the grid estimate is the next grid value."""
    crit, failing = ts.grid_gamma_crit(ts.study_world("puddle"))
    assert crit == 0.72 and max(failing) == 0.71 and 0.5 in failing


def test_random_study_is_cached_and_tabled(tmp_path):
    base = dataclasses.replace(PLAN, n_iterations=2)
    recs, skipped = ts.random_study(tmp_path, 1, base, n_gammas=2, progress=False)
    assert len(recs) == 2 and {r["mdp"] for r in recs} == {recs[0]["mdp"]}
    assert all(r["gamma"] < r["gamma_crit"] for r in recs)
    for r in recs:
        assert r["plain_total"] < r["optimal_total"]  # below gamma_crit: the plain agent fails
        assert r["reached"] == (r["final_total"] >= r["optimal_total"] - 1e-9)
    again, _ = ts.random_study(tmp_path, 1, base, n_gammas=2, progress=False)
    assert again == recs
    assert "existence LP says yes in" in ts.random_table(recs)
    with pytest.raises(ValueError, match="holds runs made with other settings"):
        ts.random_study(tmp_path, 1, dataclasses.replace(base, n_iterations=3), n_gammas=2,
                        progress=False)
