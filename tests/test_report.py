"""``rt deep report`` by stage: records (:mod:`rt.deep.records`), statistics checked against
rliable (:mod:`rt.deep.stats`), tables (:mod:`rt.deep.tables`), figures
(:mod:`rt.deep.figures`) and the command (:mod:`rt.deep.report`).

No training: every run folder is written here (config.json, evals.csv, final.json) with known
numbers. Bootstraps use 2,000 resamples and a fixed seed. The headline of every table and
figure is the last policy (``final.json`` ``last``); the best checkpoint is secondary.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from rliable import metrics

from rt.cli import main
from rt.deep import figures, records, run_files, runs, stats, tables
from rt.deep.config import TrainConfig
from rt.deep.records import RunRecord

REPS = 2_000
LAST_TD3 = [1.0, 2.0, 3.0, 4.0, 100.0]  # mean 22, IQM 3 (mean of the middle 3), max 100
LAST_RT = [200.0, 210.0, 220.0, 230.0, 240.0]  # beats every td3 seed


def make_run(path: Path, *, gamma: float, seed: int, tweak: bool = False, env: str = "Hopper-v5",
             best: float | None = None, last: float | None = None, length: float | None = None,
             distance: float | None = None, steps=(1000, 2000, 3000), returns=None,
             **options) -> Path:
    """A run folder: config.json of TrainConfig(env, gamma, seed, tweak, **options),
    evals.csv, and final.json when ``last`` or ``best`` is given (finished; the other is
    ``best = 2 last``, ``last = best / 2``)."""
    path.mkdir(parents=True)
    cfg = TrainConfig.flat(env=env, gamma=gamma, seed=seed, tweak=tweak, **options)
    (path / runs.CONFIG).write_text(json.dumps({"config": dataclasses.asdict(cfg)}))
    rets = list(returns) if returns is not None else [0.0] * len(steps)
    run_files.write_evals(path, [{"step": float(s), "return_mean": float(r), "return_std": 0.0}
                                 for s, r in zip(steps, rets, strict=True)])
    if best is not None or last is not None:
        b = {"mean": 2 * last if best is None else best, "std": 1.0, "episodes": 100,
             "step": 3000}
        lst = {"mean": best / 2 if last is None else last, "std": 1.0, "episodes": 100}
        if length is not None:
            b["length"] = lst["length"] = length
        if distance is not None:
            b["distance"] = lst["distance"] = distance
        (path / runs.FINAL).write_text(json.dumps({"best": b, "last": lst}))
    return path


@pytest.fixture
def sweep(tmp_path) -> Path:
    """A folder of run folders (the ``runs/sweep`` layout, no study.json): td3 and rt at
    gamma 0.9 and 0.99, 5 seeds each, plus one unfinished rt run at 0.99."""
    root = tmp_path / "sweep"
    for g, shift in ((0.9, 0.0), (0.99, 1000.0)):
        for s, b in enumerate(LAST_TD3):
            make_run(root / f"g{g}-no-tweak-s{s}", gamma=g, seed=s, last=b + shift,
                     length=100.0 + s, distance=2.0 * s, returns=[0, b, b + shift])
        for s, b in enumerate(LAST_RT):
            make_run(root / f"g{g}-tweak-s{s}", gamma=g, seed=s, tweak=True, last=b + shift,
                     returns=[0, b, b + shift])
    make_run(root / "g0.99-tweak-s9", gamma=0.99, seed=9, tweak=True, returns=[0, 5e6, 5e6])
    return root


def _cell(cells, method, gamma):
    (c,) = [c for c in cells if c.method == method and c.gamma == gamma]
    return c


# ------------------------------------------------------------------ statistics
def test_cells_have_the_papers_columns_and_iqm_of_known_scores(sweep):
    found = records.collect([sweep])
    assert len(found) == 21
    assert {r.method for r in found} == {"td3", "rt"}  # from config.json via method_of
    cells = stats.cell_table(found, REPS, seed=0)
    c = _cell(cells, "td3", 0.9)
    assert (c.n, c.n_unfinished, c.seeds) == (5, 0, (0, 1, 2, 3, 4))
    assert c.mean == pytest.approx(22.0)  # of the last policies
    assert c.std == pytest.approx(math.sqrt(7610 / 4))  # ddof=1: sum of squares / (n - 1)
    assert c.std == pytest.approx(np.std(LAST_TD3, ddof=1))
    assert (c.max, c.min) == (100.0, 1.0)
    assert c.iqm == pytest.approx(3.0)  # middle three of five: (2 + 3 + 4) / 3
    assert c.iqm == pytest.approx(metrics.aggregate_iqm(np.array(LAST_TD3)[:, None]))
    assert c.iqm == pytest.approx(scipy.stats.trim_mean(LAST_TD3, 0.25))
    assert c.iqm_lo <= c.iqm <= c.iqm_hi and c.mean_lo <= c.mean <= c.mean_hi
    assert c.iqm_lo >= 1.0 and c.iqm_hi <= 100.0 and c.iqm_hi > c.iqm_lo
    assert c.best_mean == pytest.approx(44.0)  # make_run: best = 2 last
    assert (c.best_max, c.best_iqm) == (200.0, pytest.approx(6.0))
    assert c.length == pytest.approx(102.0) and c.distance == pytest.approx(4.0)
    assert math.isnan(_cell(cells, "rt", 0.9).length)  # rt runs have no length in final.json
    assert c.t_eff == pytest.approx(10.0)


def test_unfinished_runs_are_excluded_from_the_final_scores(sweep):
    cells = stats.cell_table(records.collect([sweep]), REPS, seed=0)
    c = _cell(cells, "rt", 0.99)
    assert (c.n, c.n_unfinished) == (5, 1)
    assert c.mean == pytest.approx(1220.0) and c.max == 1240.0  # not the unfinished 5e6
    assert 9 not in c.seeds
    # a run trained with final_episodes=0 (best.mean NaN) has no final score either
    nan_run = make_run(sweep / "g0.99-tweak-s8", gamma=0.99, seed=8, tweak=True, best=1.0)
    (nan_run / runs.FINAL).write_text('{"best": {"mean": NaN}, "last": {"mean": NaN}}')
    found = records.collect([sweep])
    assert next(r for r in found if r.seed == 8).status == "no final score"
    c = _cell(stats.cell_table(found, REPS, seed=0), "rt", 0.99)
    assert (c.n, c.n_unfinished, c.mean) == (5, 2, pytest.approx(1220.0))


def test_iqm_ci_agrees_with_rliable_stratified_bootstrap():
    """Same scores, same reps: our percentile CI and rliable.library.get_interval_estimates'
    agree to Monte Carlo error (rliable draws from numpy's global RNG: seeded here)."""
    rly = _rliable_library()
    x = np.random.default_rng(1).normal(10.0, 2.0, size=12)
    point, lo, hi = stats.iqm_ci(x, reps=REPS, seed=0)
    pe, ie = _rliable_intervals(
        rly, {"m": x[:, None]}, lambda s: np.array([metrics.aggregate_iqm(s)]))
    assert point == pytest.approx(float(pe["m"][0]))
    width = hi - lo
    assert width > 0.5
    assert lo == pytest.approx(float(ie["m"][0, 0]), abs=0.1 * width)
    assert hi == pytest.approx(float(ie["m"][1, 0]), abs=0.1 * width)
    # reproducible: the same seed gives the same interval, another seed a different one
    assert stats.iqm_ci(x, reps=REPS, seed=0) == (point, lo, hi)
    assert stats.iqm_ci(x, reps=REPS, seed=1) != (point, lo, hi)


def test_probability_of_improvement_against_rliable():
    rly = _rliable_library()
    rt, td3 = np.array(LAST_RT), np.array(LAST_TD3)
    assert stats.probability_of_improvement(rt, td3, REPS, 0) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement(td3, rt, REPS, 0) == (0.0, 0.0, 0.0)
    assert stats.probability_of_improvement(td3, td3, REPS, 0)[0] == 0.5
    x = np.array([1.0, 3.0, 5.0, 7.0, 9.0, 11.0])
    y = np.array([2.0, 4.0, 4.0, 6.0, 8.0])
    p, lo, hi = stats.probability_of_improvement(x, y, REPS, 0)
    # P(X > Y) + P(X = Y) / 2 by counting the 30 pairs: 0 + 1 + 3 + 4 + 5 + 5 wins, no ties
    assert p == pytest.approx(18 / 30)
    assert p == pytest.approx(metrics.probability_of_improvement(x[:, None], y[:, None]))
    assert lo <= p <= hi
    poi = lambda a, b: np.array([metrics.probability_of_improvement(a, b)])  # noqa: E731
    _, ie = _rliable_intervals(rly, {"xy": [x[:, None], y[:, None]]}, poi, reps=1000)
    assert lo == pytest.approx(float(ie["xy"][0, 0]), abs=0.08)
    assert hi == pytest.approx(float(ie["xy"][1, 0]), abs=0.08)
    # ties count one half, in every bootstrap resample too (a third of these pairs tie)
    t = np.array([1.0, 1.0, 2.0, 2.0, 3.0, 3.0])
    p, lo, hi = stats.probability_of_improvement(t, t, REPS, 0)
    _, ie = _rliable_intervals(rly, {"tt": [t[:, None], t[:, None]]}, poi, reps=1000)
    assert p == 0.5 and lo < 0.5 < hi
    assert (lo, hi) == pytest.approx((float(ie["tt"][0, 0]), float(ie["tt"][1, 0])), abs=0.06)


def test_poi_table_is_against_td3_per_gamma(sweep):
    cells = stats.cell_table(records.collect([sweep]), REPS, seed=0)
    pois = stats.poi_table(cells, "", REPS, 0)
    assert [(p.gamma, p.x, p.y, p.n_x, p.n_y, p.p) for p in pois] == [
        (0.9, "rt", "td3", 5, 5, 1.0), (0.99, "rt", "td3", 5, 5, 1.0)]
    assert all(p.lo == p.hi == 1.0 for p in pois)
    every = stats.poi_table(cells, "all", REPS, 0)  # alphabetical: X = td3, Y = rt
    assert [(p.x, p.y, p.p) for p in every] == [("td3", "rt", 0.0)] * 2


def test_one_seed_gives_no_interval():
    assert stats.iqm_ci([5.0], REPS, 0)[0] == 5.0
    assert all(math.isnan(v) for v in stats.iqm_ci([5.0], REPS, 0)[1:])
    assert all(math.isnan(v) for v in stats.iqm_ci([], REPS, 0))


def test_pearson_agrees_with_corrcoef():
    rng = np.random.default_rng(3)
    a = rng.normal(size=500)
    b = 0.5 * a + rng.normal(size=500)
    assert stats.pearson(a, b) == pytest.approx(np.corrcoef(a, b)[0, 1], rel=1e-12)
    assert stats.pearson(b, a) == stats.pearson(a, b)
    assert stats.pearson(a, -2.0 * a + 7.0) == pytest.approx(-1.0, abs=1e-15)
    c = np.random.default_rng(4).normal(size=20)  # unclipped, 3c + 1 gives 1 + 2e-16
    assert stats.pearson(c, 3.0 * c + 1.0) == 1.0
    assert isinstance(stats.pearson(a.astype(np.float32), b), float)


def test_pearson_is_nan_for_a_constant_side_or_fewer_than_two_points():
    ramp = np.arange(1000.0)
    # np.full(1000, 0.1) minus its rounded mean is not all zeros: still constant, so NaN
    for a, b in [(np.full(1000, 0.1), ramp), (ramp, np.full(1000, -1.0)), ([5.0], [1.0]),
                 ([], []), ([1.0, 2.0, math.nan], [1.0, 2.0, 3.0])]:
        assert math.isnan(stats.pearson(a, b)), (a, b)
    with pytest.raises(ValueError, match="same n"):
        stats.pearson(ramp, ramp[:-1])
    with pytest.raises(ValueError, match=r"\(n,\)"):
        stats.pearson(ramp.reshape(10, 100), ramp.reshape(10, 100))


def test_learning_curve_averages_the_seeds_that_reached_each_step(tmp_path):
    a = make_run(tmp_path / "a", gamma=0.9, seed=0, steps=(0, 100, 200, 300),
                 returns=(0, 10, 20, 30))
    b = make_run(tmp_path / "b", gamma=0.9, seed=1, steps=(50, 150, 250), returns=(5, 5, 5))
    c = make_run(tmp_path / "c", gamma=0.9, seed=2, steps=(50, 150, 250), returns=(7, 7, 7))
    d = make_run(tmp_path / "d", gamma=0.9, seed=3, steps=(0, 300), returns=(1, 1))
    e = make_run(tmp_path / "e", gamma=0.9, seed=4, steps=(0, 400), returns=(0, 40))
    five = [r.series() for r in records.collect([a, b, c, d, e])]
    steps, mean, lo, hi, n = stats.curve(five, "mean", REPS, 0)
    # the union of the steps that 3 of the 5 seeds reach (400: e alone, left out)
    np.testing.assert_array_equal(steps, [0, 50, 100, 150, 200, 250, 300])
    np.testing.assert_array_equal(n, [3, 5, 5, 5, 5, 5, 3])
    inner = slice(1, 6)  # a and e: 0.1 per step (e interpolated), b = 5, c = 7, d = 1
    np.testing.assert_allclose(mean[inner], (0.2 * steps[inner] + 13) / 5)
    np.testing.assert_allclose(mean[[0, -1]], [1 / 3, 61 / 3])  # b, c not extrapolated
    assert np.all(lo <= mean) and np.all(mean <= hi) and np.all(hi - lo > 0)
    single = stats.curve([records.collect([a])[0].series()], "iqm", REPS, 0)
    np.testing.assert_allclose(single[1], [0, 10, 20, 30])
    assert np.isnan(single[2]).all() and np.isnan(single[3]).all()  # one seed: no CI
    # the IQM curve: at the inner steps over all five seeds, the mean of the middle three
    steps, iqm, lo, hi, n = stats.curve(five, "iqm", REPS, 0)
    for k in range(1, 6):
        at = [np.interp(steps[k], r[0], r[1]) for r in five]
        assert iqm[k] == pytest.approx(scipy.stats.trim_mean(at, 0.25))
        assert lo[k] <= iqm[k] <= hi[k]
    with pytest.raises(ValueError, match="statistic='median'"):
        stats.curve(five, "median")


# ------------------------------------------------------------------ inputs
def test_study_json_gives_method_and_lists_runs_not_started(tmp_path):
    study = tmp_path / "study"
    make_run(study / "runs" / "a", gamma=0.95, seed=0, tweak=True, last=7.0)
    make_run(study / "runs" / "b", gamma=0.95, seed=1, tweak=True)  # unfinished
    (study / records.STUDY).write_text(json.dumps({
        "version": 1, "env": "Hopper-v5", "axes": {"method": ["mine"]}, "seeds": [0, 1, 2],
        "fixed": {}, "command": "rt deep sweep ...",
        "runs": [{"name": n, "run_dir": f"runs/{n}", "method": "mine", "gamma": 0.95,
                  "seed": s, "values": {"method": "mine"}}
                 for n, s in (("a", 0), ("b", 1), ("c", 2))]}))
    found = records.collect([study])
    assert [(r.path.name, r.method, r.status) for r in found] == [
        ("a", "mine", "finished"), ("b", "mine", "unfinished"), ("c", "mine", "not started")]
    (c,) = stats.cell_table(found, REPS, 0)
    assert (c.method, c.n, c.n_unfinished, c.mean) == ("mine", 1, 2, 7.0)
    # another axis of the study (here tweak_lr) becomes part of the method: never pooled
    study2 = tmp_path / "study2"
    for s, lr in ((0, 1e-4), (0, 1e-5)):
        make_run(study2 / f"lr{lr}", gamma=0.95, seed=s, tweak=True, last=lr * 1e5)
    (study2 / records.STUDY).write_text(json.dumps({
        "version": 1, "env": "Hopper-v5", "axes": {"tweak_lr": [1e-4, 1e-5]}, "seeds": [0],
        "fixed": {}, "command": "rt deep sweep ...",
        "runs": [{"name": f"lr{lr}", "run_dir": f"lr{lr}", "method": "rt", "env": "Hopper-v5",
                  "gamma": 0.95, "seed": 0, "values": {"tweak_lr": lr, "method": "rt"}}
                 for lr in (1e-4, 1e-5)]}))
    cells = stats.cell_table(records.collect([study2]), REPS, 0)
    assert [(c.method, c.mean) for c in cells] == [("rt tweak_lr=0.0001", 10.0),
                                                   ("rt tweak_lr=1e-05", 1.0)]
    from rt.deep.planning import STUDY_FILE

    assert records.STUDY == STUDY_FILE
    # a study entry that contradicts the run's config.json is refused, naming the run
    text = (study / records.STUDY).read_text().replace('"gamma": 0.95, "seed": 0',
                                                      '"gamma": 0.9, "seed": 0')
    (study / records.STUDY).write_text(text)
    with pytest.raises(ValueError, match=r"runs/a: study.json says gamma=0.9"):
        records.collect([study])


def test_fresh_agents_of_two_sources_sharing_seeds_pool_as_distinct_samples(tmp_path):
    """Agents trained on the frozen r~ of different runs are told apart by their source."""
    frozen = [make_run(tmp_path / "frozen" / f"r{src}-s{seed}", gamma=0.9, seed=seed,
                       last=10.0 * src + seed, reward_from=f"studies/x/rt-g0.9-s{src}")
              for src in (0, 1) for seed in (0, 1)]
    (cell,) = stats.cell_table(records.collect([tmp_path / "frozen"]), REPS, 0)
    assert cell.method == "frozen-best" and cell.n == 4
    assert cell.seeds == ("rt-g0.9-s0:0", "rt-g0.9-s0:1", "rt-g0.9-s1:0", "rt-g0.9-s1:1")
    assert cell.scores.tolist() == [0.0, 1.0, 10.0, 11.0]
    again = make_run(tmp_path / "again", gamma=0.9, seed=1, last=5.0,
                     reward_from="elsewhere/rt-g0.9-s1")  # same source name, same seed
    with pytest.raises(ValueError, match=r"are both .* seed=1 on the r~ of rt-g0.9-s1"):
        stats.cell_table(records.collect([frozen[3], again]), REPS, 0)


def test_bad_inputs_are_refused_naming_them(tmp_path, sweep):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"empty is neither a run folder .* nor a study"):
        records.collect([empty])
    with pytest.raises(ValueError, match=r"nowhere: no such folder"):
        records.collect([tmp_path / "nowhere"])
    bad = make_run(tmp_path / "bad", gamma=0.9, seed=0, best=1.0)
    (bad / runs.CONFIG).write_text("{not json")
    with pytest.raises(ValueError, match=r"bad/config.json is damaged"):
        records.collect([bad])
    (bad / runs.CONFIG).write_text(json.dumps({"config": {"gamma": 0.9, "no_such": 1}}))
    with pytest.raises(ValueError, match=r"bad/config.json cannot be read"):
        records.collect([bad])
    unf = make_run(tmp_path / "unf" / "r", gamma=0.9, seed=0)
    with pytest.raises(ValueError, match=r"no finished runs .*unf"):
        main(["deep", "report", str(tmp_path / "unf"), "--out", str(tmp_path / "o")])
    twice = make_run(tmp_path / "twice", gamma=0.9, seed=0, best=1.0)
    with pytest.raises(ValueError, match=r"twice and .* are both Hopper-v5 td3 gamma=0.9 seed=0"):
        stats.cell_table(records.collect([twice, sweep / "g0.9-no-tweak-s0"]), REPS, 0)
    assert unf.exists()
    for argv, msg in ((["--bootstrap", "10"], "bootstrap=10, expected an integer >= 100"),
                      (["--baseline", "sac"], "baseline='sac' has no finished runs"),
                      (["--out", ""], "out is empty")):
        with pytest.raises(ValueError, match=msg):
            main(["deep", "report", str(sweep), "--out", str(tmp_path / "o"), *argv])


# ------------------------------------------------------------------ command and files
def _md_table(md: str, first_header: str, after: str = "") -> list[list[str]]:
    lines = md.splitlines()
    skip = next(i for i, line in enumerate(lines) if line.startswith(after)) if after else 0
    start = next(i for i, line in enumerate(lines)
                 if i >= skip and line.startswith(f"| {first_header} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_command_writes_consistent_files(sweep, tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["deep", "report", str(sweep), "--out", str(out), "--bootstrap", str(REPS),
                 "--curve-bootstrap", "200", "--seed", "3"]) == 0
    stdout = capsys.readouterr().out
    names = ["report.md", "report.csv", "poi.csv", "paper_table.csv", "report.tex",
             "return_vs_gamma.png", "learning_curves.png", "performance_profiles.png"]
    for name in names:
        assert (out / name).stat().st_size > 0
        assert f"wrote {out / name}" in stdout
    command = f"rt deep report {sweep} --out {out} --format png --bootstrap {REPS}"
    md = (out / "report.md").read_text()
    for name in ("report.md", "report.csv", "poi.csv", "paper_table.csv", "report.tex"):
        assert command in (out / name).read_text().splitlines()[0], name
    assert md.count(command) == 4  # first line and the three figure captions
    assert "| td3 | 0.9 |" in stdout and "P(X > Y)" in stdout  # the tables on stdout
    assert "excluded" in stdout and "g0.99-tweak-s9" in stdout

    # the Markdown table's numbers are the CSV's, rounded
    with (out / "report.csv").open() as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    md_rows = _md_table(md, "env")
    assert len(md_rows) == len(rows) == 4
    for m, c in zip(md_rows, rows, strict=True):
        assert (m[1], float(m[2])) == (c["method"], float(c["gamma"]))
        assert (int(m[4]), int(m[5])) == (int(c["n"]), int(c["n_unfinished"]))
        mean, std = (float(v) for v in m[6].split("±"))
        assert mean == pytest.approx(float(c["last_mean"]), abs=0.051)
        assert std == pytest.approx(float(c["last_std"]), abs=0.051)
        iqm, lo, hi = (float(v) for v in re.findall(r"-?\d+\.\d+", m[7]))
        for v, k in ((iqm, "last_iqm"), (lo, "last_iqm_ci_low"), (hi, "last_iqm_ci_high")):
            assert v == pytest.approx(float(c[k]), abs=0.051)
        assert float(m[8]) == pytest.approx(float(c["last_max"]), abs=0.051)
    td3 = next(c for c in rows if c["method"] == "td3" and c["gamma"] == "0.9")
    assert float(td3["last_mean"]) == 22.0 and float(td3["last_iqm"]) == pytest.approx(3.0)
    assert float(td3["best_mean"]) == 44.0  # the best checkpoint's: secondary
    assert [r for r in md_rows if r[1] == "rt"][0][9] == ""  # no length: blank
    best_rows = _md_table(md, "env", after=f"## The {tables.BEST_LABEL}")
    assert [(r[1], r[2], r[4]) for r in best_rows][0] == ("td3", "0.9", "44.0 ± 87.2")
    assert "## Unfinished runs" in md and "g0.99-tweak-s9" in md
    assert "Few seeds" not in md and "scores file" not in md.split("Final score")[0]
    assert "| td3 | 22.0 ± 43.6 | 1022.0 ± 43.6 |" not in md  # gammas decrease: 0.99 first
    assert "| td3 | 1022.0 ± 43.6 | 22.0 ± 43.6 |" in md
    assert b"rt deep report" in (out / "return_vs_gamma.png").read_bytes()  # PNG text chunk

    # LaTeX: one row per cell in the last policy's and the best checkpoint's tabulars, one
    # per pair in the third, then the paper's layout: 2 methods x (last mean +- std, last
    # max, best mean +- std, best max)
    tex = (out / "report.tex").read_text()
    tabulars = re.findall(r"\\midrule\n(.*?)\\bottomrule", tex, flags=re.S)
    assert [t.count("\\\\") for t in tabulars] == [4, 4, 2, 8]
    assert "Hopper-v5 & $\\gamma = 0.99$ & $\\gamma = 0.9$ \\\\" in tex
    assert "$22.0 \\pm 43.6$" in tex
    with (out / "poi.csv").open() as f:
        poi = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert [(p["x"], p["y"], float(p["p_x_beats_y"])) for p in poi] == [("rt", "td3", 1.0)] * 2


def test_pdf_and_svg_figures(sweep, tmp_path, capsys):
    for fmt, magic in (("pdf", b"%PDF"), ("svg", b"<?xml")):
        out = tmp_path / fmt
        assert main(["deep", "report", "--runs", str(sweep), "--out", str(out), "--format", fmt,
                     "--bootstrap", "200", "--curve-bootstrap", "100"]) == 0
        assert (out / f"return_vs_gamma.{fmt}").read_bytes().startswith(magic)
        assert (out / f"learning_curves.{fmt}").stat().st_size > 0


def _records(env: str, method: str, gamma: float, last, best=None,
             evals=()) -> list[RunRecord]:
    """Finished records in memory: one per seed, ``last`` and ``best`` (default 2 last) as
    final.json's means, ``evals`` (per seed: (step, return) pairs) as evals.csv's rows."""
    best = [2 * v for v in last] if best is None else best
    evals = evals or [()] * len(last)
    return [RunRecord(Path(f"/nowhere/{method}-g{gamma}-s{s}"), env, method, gamma, s,
                      "finished", {"best": {"mean": b}, "last": {"mean": v}},
                      tuple({"step": float(t), "return_mean": float(y)} for t, y in e))
            for s, (v, b, e) in enumerate(zip(last, best, evals, strict=True))]


def _close(fig) -> None:
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_return_vs_gamma_plots_the_last_policy(sweep):
    cells = stats.cell_table(records.collect([sweep]), REPS, 0)
    fig = figures.plot_return_vs_gamma(cells)
    (ax,) = [a for a in fig.axes if a.get_title() == "Hopper-v5"]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    for m in ("td3", "rt"):
        cs = sorted((c for c in cells if c.method == m), key=lambda c: c.gamma)
        np.testing.assert_allclose(lines[m].get_xdata(), [1 - c.gamma for c in cs])
        np.testing.assert_allclose(lines[m].get_ydata(), [c.mean for c in cs])  # last policy
        best = lines[f"{m}: best checkpoint (optimistic), mean"]
        np.testing.assert_allclose(best.get_ydata(), [c.best_mean for c in cs])
        assert best.get_linestyle() == "--"
    np.testing.assert_allclose(lines["td3"].get_ydata(), [22.0, 1022.0])
    assert "95% bootstrap CI of the mean" in ax.get_ylabel()  # what the band is
    assert {c.get_label() for c in ax.collections} == {"td3", "rt"}  # each curve's band
    assert ax.get_xscale() == "log"
    # the top axis's T_eff = 10 and 100 sit exactly above gamma = 0.9 and 0.99
    fig.canvas.draw()
    (top,) = [c for c in ax.child_axes]
    assert "T_{\\mathrm{eff}}" in top.get_xlabel()
    np.testing.assert_allclose(top.get_xticks(), [10.0, 100.0])
    for g in (0.9, 0.99):
        px = ax.transData.transform((1 - g, 0))[0]
        assert top.transData.transform((1 / (1 - g), 0))[0] == pytest.approx(px)
    _close(fig)


def test_the_headline_is_the_last_policy(tmp_path, capsys):
    """A run whose best checkpoint scores 10 and whose last policy scores 1 shows 1 in every
    headline: the per-cell table, report.csv's last_* columns, the paper's layout, the
    return-vs-gamma figure, the probability of improvement; 10 only as the best checkpoint,
    labelled optimistic."""
    root = tmp_path / "s"
    make_run(root / "a-s0", gamma=0.9, seed=0, best=10.0, last=1.0)
    make_run(root / "a-g99-s0", gamma=0.99, seed=0, best=10.0, last=1.0)
    make_run(root / "b-s0", gamma=0.9, seed=0, tweak=True, best=2.0, last=5.0)
    cells = stats.cell_table(records.collect([root]), REPS, 0)
    c = _cell(cells, "td3", 0.9)
    assert (c.mean, c.iqm, c.max, c.best_mean) == (1.0, 1.0, 1.0, 10.0)
    main_md, best_md, _ = tables.markdown_tables(cells, [])
    assert "| Hopper-v5 | td3 | 0.9 | 10.0 | 1 | 0 | 1.0 | 1.0 | 1.0 |" in main_md
    assert "| Hopper-v5 | td3 | 0.9 | 1 | 10.0 | 10.0 | 10.0 |" in best_md
    assert "td3 | 1.0 |" in tables.paper_markdown(cells).split("best checkpoint")[0]
    (p,) = stats.poi_table(cells, "", REPS, 0)  # on the last policies: rt 5 beats td3 1
    assert (p.x, p.y, p.p) == ("rt", "td3", 1.0)
    fig = figures.plot_return_vs_gamma(cells)
    line = next(ln for ln in fig.axes[0].get_lines() if ln.get_label() == "td3")
    np.testing.assert_allclose(line.get_ydata(), [1.0, 1.0])
    _close(fig)
    out = tmp_path / "o"
    assert main(["deep", "report", str(root), "--out", str(out), "--bootstrap", "200",
                 "--curve-bootstrap", "100"]) == 0
    with (out / "report.csv").open() as f:
        row = next(r for r in csv.DictReader(line for line in f if not line.startswith("#"))
                   if r["method"] == "td3" and r["gamma"] == "0.9")
    assert (float(row["last_mean"]), float(row["best_mean"])) == (1.0, 10.0)
    md = (out / "report.md").read_text()
    assert f"## The {tables.BEST_LABEL}" in md
    assert md.index("## The last policy") < md.index("## The best checkpoint")
    assert tables.BEST_LABEL == "best checkpoint (optimistic: the max over evaluations)"


def test_no_return_vs_gamma_figure_with_one_gamma(tmp_path, capsys):
    """One gamma per env: no figure (plot_return_vs_gamma returns None, the command writes
    none and says so); with two envs of which one has 2 gammas, only that env's panel."""
    one = stats.cell_table(_records("E", "td3", 0.9, [1.0, 2.0])
                           + _records("E", "rt", 0.9, [3.0, 4.0]), REPS, 0)
    assert figures.plot_return_vs_gamma(one) is None
    two = one + stats.cell_table(_records("F", "td3", 0.9, [1.0, 2.0])
                                 + _records("F", "td3", 0.99, [1.0, 2.0]), REPS, 0)
    fig = figures.plot_return_vs_gamma(two)
    assert [a.get_title() for a in fig.axes if a.get_title()] == ["F"]
    _close(fig)
    root = tmp_path / "s"
    for s_ in (0, 1):
        make_run(root / f"td3-s{s_}", gamma=0.9, seed=s_, last=1.0 + s_)
    out = tmp_path / "o"
    assert main(["deep", "report", str(root), "--out", str(out), "--bootstrap", "200",
                 "--curve-bootstrap", "100"]) == 0
    assert not (out / "return_vs_gamma.png").exists()
    assert "No return-vs-γ figure (return_vs_gamma.png not written)" in (
        out / "report.md").read_text()
    assert (out / "performance_profiles.png").stat().st_size > 0
    assert "no return_vs_gamma.png: every env has one gamma" in capsys.readouterr().out


def test_return_vs_gamma_legend_lies_inside_the_figure_below_the_panels():
    """Seven methods on three envs (the testbed study): one legend, each label once, at most
    4 columns, fully inside the saved figure and below every panel's decorations."""
    methods = [f"method-{i} with a long name" for i in range(7)]
    cells = stats.cell_table([r for env in ("E1", "E2", "E3") for m in methods
                              for g in (0.3, 0.5, 0.7)
                              for r in _records(env, m, g, [1.0, 3.0])], 200, 0)
    fig = figures.plot_return_vs_gamma(cells)
    fig.canvas.draw()
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert len(labels) == len(set(labels)) == 2 * len(methods)  # last (and band), best
    assert legend._ncols == 4
    box, renderer = legend.get_window_extent(), fig.canvas.get_renderer()
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1
    assert fig.bbox.y0 <= box.y0 and box.y1 <= fig.bbox.y1
    for ax in fig.axes:
        if ax.get_title():
            assert box.y1 <= ax.get_tightbbox(renderer).y0  # under the x label, not over it
    _close(fig)


def test_learning_curves_are_iqm_curves_with_a_labelled_band(sweep):
    fig = figures.plot_learning_curves(records.collect([sweep]), 200, 0)
    ax = next(a for a in fig.axes if "0.99" in a.get_title())
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    td3 = "td3: IQM, 95% bootstrap CI over 5 seeds"
    rt = "rt: IQM, 95% bootstrap CI over 6 seeds"  # the unfinished rt run enters
    assert set(lines) == {td3, rt}
    np.testing.assert_allclose(lines[td3].get_xdata(), [1000, 2000, 3000])
    np.testing.assert_allclose(lines[td3].get_ydata(),
                               [0, 3, 1003])  # IQMs of [0, b, b + 1000] over seeds
    # rt at step 2000: 200 ... 240 and the unfinished 5e6; the IQM drops 200 and 5e6
    np.testing.assert_allclose(lines[rt].get_ydata()[1], (210 + 220 + 230 + 240) / 4)
    # every band says what it is: the legend entry of its curve
    assert sorted(c.get_label() for c in ax.collections) == sorted([td3, rt])
    (legend,) = fig.legends
    assert td3 in [t.get_text() for t in legend.get_texts()]
    _close(fig)
    # one seed: a line, no band, and the label says so; runs that stop early: "up to"
    short = _records("E", "a", 0.9, [1.0], evals=[[(0, 1), (10, 2)]]) + _records(
        "E", "b", 0.9, [1.0, 1.0, 1.0],
        evals=[[(0, 1), (10, 2), (20, 3)], [(0, 1), (10, 2), (20, 3)], [(0, 1), (10, 2)]])
    fig = figures.plot_learning_curves(short, 200, 0)
    (ax,) = [a for a in fig.axes if a.get_visible()]
    assert {ln.get_label() for ln in ax.get_lines()} == {
        "a: 1 seed (no CI)", "b: IQM, 95% bootstrap CI over up to 3 seeds"}
    assert [c.get_label() for c in ax.collections] == [
        "b: IQM, 95% bootstrap CI over up to 3 seeds"]
    _close(fig)
    with pytest.raises(ValueError, match="no run has evaluations"):
        figures.plot_learning_curves(_records("E", "a", 0.9, [1.0]))


def test_performance_profile_is_the_fraction_of_runs_above_each_threshold():
    """By hand: of the scores 1, 2, 2, 5, 9, above 2 are 2 of 5 (strictly), above 0 all, above
    9 none; rliable's score distribution gives the same; the figure plots it, normalized on
    the testbeds between puddle-staying (0) and the optimum (1)."""
    x = np.array([1.0, 2.0, 2.0, 5.0, 9.0])
    taus = np.array([0.0, 1.5, 2.0, 4.0, 9.0])
    profile, lo, hi = stats.performance_profile(x, taus, REPS, 0)
    np.testing.assert_allclose(profile, [5 / 5, 4 / 5, 2 / 5, 2 / 5, 0 / 5])
    np.testing.assert_allclose(profile, _rliable_library().score_distributions(x, taus))
    assert np.all(lo <= profile) and np.all(profile <= hi)
    assert (lo[0], hi[0], lo[-1], hi[-1]) == (1.0, 1.0, 0.0, 0.0)  # all on one side
    assert 0.0 <= lo[2] < 0.4 < hi[2] <= 1.0
    assert np.isnan(stats.performance_profile([3.0], taus)[1]).all()  # one run: no band
    from rt.deep.envs import PUDDLE_ID, PUDDLE_TOTALS

    puddle, optimum = PUDDLE_TOTALS[PUDDLE_ID]["puddle"], PUDDLE_TOTALS[PUDDLE_ID]["optimal"]
    last = [puddle, puddle, optimum, optimum, (puddle + optimum) / 2]  # 0, 0, 1, 1, 0.5
    cells = stats.cell_table(_records(PUDDLE_ID, "rt", 0.5, last)
                             + _records("Hopper-v5", "rt", 0.97, [100.0, 300.0]), 200, 0)
    fig = figures.plot_performance_profiles(cells, 200, 0)
    axes = {a.get_title(): a for a in fig.axes if a.get_visible()}
    ax = axes[f"{PUDDLE_ID}, $\\gamma$ = 0.5 (last policy)"]
    assert "normalized" in ax.get_xlabel() and "puddle-staying" in ax.get_xlabel()
    (line,) = ax.get_lines()
    tau, frac = line.get_xdata(), line.get_ydata()
    for t in (-0.01, 0.25, 0.75, 0.99):
        k = int(np.argmin(np.abs(tau - t)))
        assert frac[k] == pytest.approx(np.mean(np.array([0, 0, 1, 1, 0.5]) > tau[k]))
    assert line.get_label() == "rt: 5 runs, 95% bootstrap CI"
    assert [c.get_label() for c in ax.collections] == ["rt: 5 runs, 95% bootstrap CI"]
    hop = axes["Hopper-v5, $\\gamma$ = 0.97 (last policy)"]
    assert hop.get_xlabel() == "return τ (raw)"
    _close(fig)


def _rliable_library():
    """``rliable.library`` (importable with the report extra's ``pandas<3``: rliable 1.2 needs
    arch < 8, which does not import with pandas 3)."""
    from rliable import library

    return library


def test_gamma_one_is_drawn_right_of_the_largest_gamma_below_one():
    np.testing.assert_allclose(figures.gamma_position([0.9, 0.99, 1.0]), [0.1, 0.01, 0.0025])
    cells = stats.cell_table([r for g in (0.9, 1.0) for r in _records("E", "td3", g, [1.0, 3.0])],
                             200, 0)
    fig = figures.plot_return_vs_gamma(cells)
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.get_lines()[0].get_xdata(), [0.1, 0.025])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.9", "1"]
    assert [t.get_text() for t in ax.child_axes[0].get_xticklabels()] == ["10", r"$\infty$"]
    _close(fig)


def _rliable_intervals(rly, scores: dict, func, reps: int = REPS):
    """``rly.get_interval_estimates(scores, func, reps=reps)`` with numpy's global RNG seeded
    (rliable 1.2 draws its resamples from it, whatever ``random_state`` says) and restored."""
    state = np.random.get_state()  # noqa: NPY002 - rliable uses the legacy global RNG
    np.random.seed(0)  # noqa: NPY002
    try:
        return rly.get_interval_estimates(scores, func, reps=reps)
    finally:
        np.random.set_state(state)  # noqa: NPY002


# ------------------------------------------------------------------ scores files
def _scores_of(found, path: Path, *, comment: str = "# from the synthetic sweep") -> Path:
    """A scores file with the final numbers of ``found`` (finished run folders)."""
    lines = [comment, "env,method,gamma,seed,last,best,length,distance,steps,best_length,"
                      "best_distance"]
    for r in found:
        b, lst = r.final["best"], r.final["last"]
        lines.append(",".join([r.env, r.method, repr(r.gamma), str(r.seed), repr(lst["mean"]),
                               repr(b["mean"]), str(lst.get("length", "")),
                               str(lst.get("distance", "")), "3000", str(b.get("length", "")),
                               str(b.get("distance", ""))]))
        if r.seed == 2:
            lines.append("# a comment between rows")
    path.write_text("\n".join(lines) + "\n")
    return path


def _csv_rows(path: Path) -> list[list[str]]:
    with path.open() as f:
        return list(csv.reader(line for line in f if not line.startswith("#")))


def test_scores_file_gives_the_cells_of_equivalent_run_folders(sweep, tmp_path, capsys):
    import shutil

    shutil.rmtree(sweep / "g0.99-tweak-s9")  # the unfinished run: a scores file has none
    folders = records.collect([sweep])
    scores = _scores_of(folders, tmp_path / "scores.csv")
    from_csv = records.read_scores(scores)
    assert len(from_csv) == len(folders) == 20
    assert all(r.finished and r.steps.size == 0 and r.path == scores for r in from_csv)
    assert from_csv[0].line == 3 and from_csv[0].where == f"{scores}, line 3"  # after 2 lines
    a = stats.cell_table(folders, REPS, 0)
    b = stats.cell_table(from_csv, REPS, 0)
    assert len(a) == len(b) == 4
    for ca, cb in zip(a, b, strict=True):
        for f in dataclasses.fields(stats.Cell):
            va, vb = getattr(ca, f.name), getattr(cb, f.name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb)
            elif isinstance(va, float) and math.isnan(va):
                assert math.isnan(vb), f.name
            else:
                assert va == vb, f.name
    td3 = _cell(b, "td3", 0.9)
    assert (td3.mean, td3.max, td3.iqm, td3.best_mean) == (22.0, 100.0, pytest.approx(3.0), 44.0)
    assert td3.length == pytest.approx(102.0) and math.isnan(_cell(b, "rt", 0.9).length)

    # the command: the same report.csv and paper_table.csv as from the folders
    outs = {}
    for kind, argv in (("folders", [str(sweep)]), ("scores", ["--scores", str(scores)])):
        outs[kind] = tmp_path / kind
        assert main(["deep", "report", *argv, "--out", str(outs[kind]), "--bootstrap",
                     str(REPS), "--curve-bootstrap", "100"]) == 0
    stdout = capsys.readouterr().out
    for name in ("report.csv", "paper_table.csv", "poi.csv"):
        assert _csv_rows(outs["folders"] / name) == _csv_rows(outs["scores"] / name), name
    first = (outs["scores"] / "report.csv").read_text().splitlines()[0]
    assert first == (f"# regenerate with: rt deep report --scores {scores} --out "
                     f"{outs['scores']} --format png --bootstrap {REPS} --curve-bootstrap 100 "
                     "--seed 0")
    md = (outs["scores"] / "report.md").read_text()
    assert "20 of the runs come from scores files" in md and "no learning curves" in md
    assert "environment steps per run: 3000" in md
    assert "No learning curves (learning_curves.png not written)" in md
    assert not (outs["scores"] / "learning_curves.png").exists()
    assert (outs["scores"] / "return_vs_gamma.png").stat().st_size > 0
    assert "20 run(s) from scores files: final numbers only, no learning curves" in stdout


def test_scores_file_beside_run_folders(sweep, tmp_path):
    extra = tmp_path / "extra.csv"
    extra.write_text("env,method,gamma,seed,last\nHopper-v5,td3,0.9,7,50\n")
    found = records.collect([sweep], [extra, extra])  # the same file twice: once
    assert len(found) == 22 and found[-1].where == f"{extra}, line 2"
    c = _cell(stats.cell_table(found, REPS, 0), "td3", 0.9)
    assert c.seeds == (0, 1, 2, 3, 4, 7) and c.mean == pytest.approx((110.0 + 50.0) / 6)
    assert math.isnan(c.best_mean)  # seed 7 has no best: no mean of best over the cell
    # a row that is also a run folder is refused, naming both
    extra.write_text("env,method,gamma,seed,last\nHopper-v5,td3,0.9,0,50\n")
    with pytest.raises(ValueError, match=r"g0.9-no-tweak-s0 and .*extra.csv, line 2 are both "
                                         r"Hopper-v5 td3 gamma=0.9 seed=0"):
        stats.cell_table(records.collect([sweep], [extra]), REPS, 0)


@pytest.mark.parametrize(("text", "message"), [
    ("# c\nenv,method,gamma,seed,best\n", r"line 2 \(header\): no column 'last'"),
    ("env,method,gamma,seed,last,lenght\n", r"line 1 \(header\): column 'lenght' unknown"),
    ("env,method,gamma,seed,last\nH,td3,0.9,0,1\nH,td3,0.9,1,abc\n",
     r"line 3, column 'last': 'abc' is not a number"),
    ("env,method,gamma,seed,last,best\nH,td3,0.9,0,1,\nH,td3,0.9,1,2,x\n",
     r"line 3, column 'best': 'x' is not a number"),
    ("env,method,gamma,seed,last\nH,td3,0.9,0,1\n# c\nH,rt,0.9,0,1\nH,td3,0.90,0,2\n",
     r"line 5, columns env, method, gamma, seed: H td3 gamma=0.9 seed=0 again \(first on "
     r"line 2\)"),
    ("env,method,gamma,seed,last\nH,td3,0.9,0.5,1\n", r"line 2, column 'seed': '0.5' is not an"),
    ("env,method,gamma,seed,last\nH,td3,1.5,0,1\n", r"line 2, column 'gamma': '1.5', expected"),
    ("env,method,gamma,seed,last\nH,,0.9,0,1\n", r"line 2, column 'method': empty"),
    ("env,method,gamma,seed,last\nH,td3,0.9,0,nan\n", r"line 2, column 'last': 'nan', expected"),
    ("env,method,gamma,seed,last\nH,td3,0.9,0\n", r"line 2: 4 values, the header has 5"),
    ("# only a comment\n", r"no header line"),
    ("env,method,gamma,seed,last\n", r"a header but no rows"),
])
def test_bad_scores_files_are_refused_naming_file_line_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(path)) + r".*" + message):
        records.read_scores(path)


def test_scores_option_is_checked(tmp_path):
    with pytest.raises(ValueError, match=r"nowhere.csv: cannot read the scores file"):
        main(["deep", "report", "--scores", str(tmp_path / "nowhere.csv"), "--out",
              str(tmp_path / "o")])
    with pytest.raises(ValueError, match=r"runs and scores are empty"):
        main(["deep", "report", "--out", str(tmp_path / "o")])
    two = tmp_path / "two.csv"  # 2 seeds: the report warns that its CIs are not reliable
    two.write_text("env,method,gamma,seed,last\nH,td3,0.9,0,1\nH,td3,0.9,1,3\n")
    assert main(["deep", "report", "--scores", str(two), "--out", str(tmp_path / "o"),
                 "--bootstrap", "100"]) == 0
    md = (tmp_path / "o" / "report.md").read_text()
    assert "Few seeds: 1 of the 1 cells have fewer than 5" in md
    assert "| H | td3 | 0.9 | 10.0 | 2 | 0 | 2.0 ± 1.4 | 2.0 [1.0, 3.0] | 3.0 |" in md


# ------------------------------------------------------------------ the paper's layout
def test_paper_layout_has_the_per_cell_numbers_gammas_decreasing(tmp_path):
    """The last policy's blocks first, then the best checkpoint's (here best = last + 1000;
    Walker2d's rows have no best: blank)."""
    path = tmp_path / "s.csv"
    rows = ["env,method,gamma,seed,last,best"]
    for g, shift in ((0.99, 0), (1.0, 100), (0.995, 200)):
        rows += [f"Hopper-v5,td3,{g},{s},{b + shift},{b + shift + 1000}"
                 for s, b in enumerate(LAST_TD3)]
        rows += [f"Hopper-v5,rt,{g},{s},{b + shift},{b + shift + 1000}"
                 for s, b in enumerate(LAST_RT)]
    rows += ["Walker2d-v5,rt,0.99,0,5,", "Walker2d-v5,rt,0.99,1,7,", "Walker2d-v5,td3,0.9,0,3,"]
    path.write_text("\n".join(rows) + "\n")
    cells = stats.cell_table(records.read_scores(path), REPS, 0)
    md = tables.paper_markdown(cells)
    for name, mean, std, mx in (("last policy", "mean", "std", "max"),
                                ("best checkpoint (optimistic)", "best_mean", "best_std",
                                 "best_max")):
        for stat in ("mean ± std", "max"):
            table = _md_table(md, f"Hopper-v5: {name}: {stat}")
            header = next(line for line in md.splitlines()
                          if line.startswith(f"| Hopper-v5: {name}: {stat} |"))
            assert header == f"| Hopper-v5: {name}: {stat} | γ = 1 | γ = 0.995 | γ = 0.99 |"
            assert [r[0] for r in table] == ["td3", "rt"]  # td3 first, as the per-cell table
            for r in table:
                for text, g in zip(r[1:], (1.0, 0.995, 0.99), strict=True):
                    c = _cell([c for c in cells if c.env == "Hopper-v5"], r[0], g)
                    want = (f"{getattr(c, mean):.1f} ± {getattr(c, std):.1f}"
                            if stat != "max" else f"{getattr(c, mx):.1f}")
                    assert text == want
    assert _md_table(md, "Hopper-v5: last policy: mean ± std")[0][1] == "122.0 ± 43.6"  # td3, 1
    assert _md_table(md, "Hopper-v5: last policy: max")[1][2] == "440.0"  # rt, gamma 0.995
    assert _md_table(md, "Hopper-v5: best checkpoint (optimistic): max")[1][2] == "1440.0"
    assert md.index("last policy: mean") < md.index("best checkpoint (optimistic): mean")
    assert "Hopper-v5, final score of the last policy over seeds (5 seeds per cell)" in md
    assert (f"Hopper-v5, final score of the {tables.BEST_LABEL} over seeds (5 seeds per "
            "cell)") in md
    # Walker2d: cells of 2 and 1 seeds (each cell says its n), a gamma one method lacks
    walker = _md_table(md, "Walker2d-v5: last policy: mean ± std")
    assert walker == [["td3", "", "3.0 (n=1)"], ["rt", "6.0 ± 1.4 (n=2)", ""]]
    assert _md_table(md, "Walker2d-v5: best checkpoint (optimistic): mean ± std") == [
        ["td3", "", ""], ["rt", "", ""]]  # no best recorded
    # the CSV: the same numbers at full precision, gammas decreasing over all envs
    csv_rows = list(csv.DictReader(io_lines(tables.paper_csv_text(cells, "rt deep report x"))))
    assert list(csv_rows[0]) == ["env", "method", "statistic", "1.0", "0.995", "0.99", "0.9"]
    assert {r["statistic"] for r in csv_rows} == {"mean", "std", "max", "n", "best_mean",
                                                  "best_std", "best_max"}
    for r in csv_rows:
        for g in ("1.0", "0.995", "0.99", "0.9"):
            cs = [c for c in cells if (c.env, c.method, c.gamma) == (r["env"], r["method"],
                                                                       float(g))]
            if not cs:
                assert r[g] == ""
                continue
            want = getattr(cs[0], r["statistic"])
            if math.isnan(want):  # the std of one seed, Walker2d's missing best
                assert r[g] == "" and (r["env"] == "Walker2d-v5" or r["statistic"] == "std")
            else:
                assert float(r[g]) == pytest.approx(want, rel=1e-15)
    by = {(r["env"], r["method"], r["statistic"]): r for r in csv_rows}
    assert float(by[("Hopper-v5", "td3", "std")]["0.99"]) == pytest.approx(np.std(LAST_TD3,
                                                                                 ddof=1))
    assert by[("Walker2d-v5", "rt", "std")]["0.99"] == repr(float(np.std([5.0, 7.0], ddof=1)))
    tex = tables.paper_latex(cells)
    assert r"Hopper-v5 & $\gamma = 1$ & $\gamma = 0.995$ & $\gamma = 0.99$ \\" in tex
    assert r"td3 last avg. & $122.0 \pm 43.6$ & $222.0 \pm 43.6$ & $22.0 \pm 43.6$ \\" in tex
    assert r"rt last max & 340.0 & 440.0 & 240.0 \\" in tex
    assert r"rt best max & 1340.0 & 1440.0 & 1240.0 \\" in tex
    assert r"rt last avg. & $6.0 \pm 1.4$ (n=2) &  \\" in tex


def io_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if not line.startswith("#")]


def test_a_cell_that_pools_precisions_is_named_and_the_report_warns(tmp_path, capsys):
    """``auto`` resolves per machine (bf16 with AMX, fp32 without); a cell whose seeds
    computed in different precisions is pooled, and said so: by seed, with a resume on the
    other kind of machine shown as fp32->bf16."""
    root = tmp_path / "study"
    fp32, bf16 = {"auto_precision": "fp32"}, {"auto_precision": "bf16"}
    for seed, resumed in ((0, []), (1, []), (2, [{"step": 1000, "machine": bf16}])):
        run = make_run(root / f"rt-s{seed}", gamma=0.9, seed=seed, tweak=True, last=10.0 + seed)
        payload = json.loads((run / runs.CONFIG).read_text())
        (run / runs.CONFIG).write_text(json.dumps({**payload, "machine": fp32,
                                                   "resumed": resumed}))
    for seed in (0, 1):  # TD3 has no tweaker: its tweak_precision does not count
        make_run(root / f"td3-s{seed}", gamma=0.9, seed=seed, last=5.0)
    found = records.collect([root])
    by_seed = {r.seed: r.precision for r in found if r.method != "td3"}
    assert by_seed[0] == by_seed[1] != by_seed[2]
    assert "tweak_precision=fp32->bf16" in by_seed[2] and "tweak_precision=fp32" in by_seed[0]
    assert all("tweak" not in r.precision for r in found if r.method == "td3")
    (line,) = records.mixed_precision(found)
    assert line.startswith("Hopper-v5 rt gamma=0.9 pools runs of different precisions")
    assert "seeds 0, 1: " in line and "seeds 2: " in line
    assert main(["deep", "report", str(root), "--out", str(tmp_path / "out"),
                 "--bootstrap", "200"]) == 0
    assert f"warning: {line}" in capsys.readouterr().out
    assert records.mixed_precision([r for r in found if r.seed != 2]) == []


def test_two_studies_in_one_folder_are_both_reported_and_never_pooled(tmp_path, capsys):
    """A second sweep into the same --out with other fixed options (here lr) used to replace
    study.json: the report then showed only the second study's runs."""
    from rt.deep import planning
    from rt.deep.commands import sweep as sweep_cmd

    out = tmp_path / "o"
    for gamma, lr, best in ((0.9, 3e-4, 5.0), (0.8, 1e-3, 9.0)):
        cfg = sweep_cmd.Config(grid=(f"gamma={gamma}", "method=td3"), seeds=("0",),
                               out=str(out), train_args=f"--env Hopper-v5 --lr {lr}")
        s, out_ = sweep_cmd.load(cfg)
        planned = planning.plan(s, out_)
        make_run(planned[0].run_dir, gamma=gamma, seed=0, lr=lr, last=best)
        planning.write_study(s, planned, out_, sweep_cmd.command_line(cfg))
    found = records.collect([out])
    assert sorted((r.method, r.gamma, r.status) for r in found) == [
        ("td3 lr=0.0003", 0.9, "finished"), ("td3 lr=0.001", 0.8, "finished")]
    assert "holds 2 studies (fixed options differ in lr)" in capsys.readouterr().err


def test_a_reference_cell_is_a_line_across_the_return_vs_gamma_figure(tmp_path):
    """--reference td3@0.9999 (Swimmer's long-horizon agent): that cell is a horizontal line
    at its last-policy mean with its CI band, not a point of the gamma axis; a reference
    without runs, or malformed, is refused naming it."""
    from rt.deep.commands import report as command

    recs = (_records("Swimmer-v5", "td3", 0.9, [20.0, 22.0]) + _records("Swimmer-v5", "td3",
            0.99, [40.0, 44.0]) + _records("Swimmer-v5", "rt", 0.9, [30.0, 36.0])
            + _records("Swimmer-v5", "rt", 0.99, [50.0, 60.0])
            + _records("Swimmer-v5", "td3", 0.9999, [300.0, 340.0]))
    cells = stats.cell_table(recs, REPS, 0)
    ref = next(c for c in cells if c.gamma == 0.9999)
    fig = figures.plot_return_vs_gamma(cells, reference=("td3", 0.9999))
    (ax,) = [a for a in fig.axes if a.get_title()]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    label = "td3 at γ = 0.9999 (reference, 2 seeds)"
    assert np.allclose(lines[label].get_ydata(), ref.mean)  # horizontal, at its mean
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.9", "0.99"]  # not a point
    assert np.allclose(lines["td3"].get_ydata(), [21.0, 42.0])
    _close(fig)
    without = figures.plot_return_vs_gamma(cells)
    (ax,) = [a for a in without.axes if a.get_title()]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.9", "0.99", "0.9999"]
    _close(without)
    # one gamma besides the reference (Swimmer's gamma 0.99 cells before 0.97 and 0.9 have
    # run): a panel of points with bars against the line; without the reference, none
    at_099 = [c for c in cells if c.gamma in (0.99, 0.9999)]
    fig = figures.plot_return_vs_gamma(at_099, reference=("td3", 0.9999))
    (ax,) = [a for a in fig.axes if a.get_title()]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.99"]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert np.allclose(lines[label].get_ydata(), ref.mean)
    assert np.allclose(lines["rt"].get_ydata(), [55.0]) and len(ax.collections) >= 4  # bars
    _close(fig)
    assert figures.plot_return_vs_gamma([c for c in at_099 if c.gamma == 0.99]) is None
    assert command.parse_reference("td3@0.9999") == ("td3", 0.9999)
    for bad in ("td3", "td3@", "@0.9", "td3@1.5", "td3@x"):
        with pytest.raises(ValueError, match=re.escape(f"reference={bad!r}")):
            command.parse_reference(bad)
    root = tmp_path / "s"
    make_run(root / "td3-s0", gamma=0.9, seed=0, last=1.0)
    with pytest.raises(ValueError, match=r"reference='td3@0.9999' has no finished runs; "
                                         r"cells: td3@0.9"):
        main(["deep", "report", str(root), "--out", str(tmp_path / "o"), "--reference",
              "td3@0.9999", "--bootstrap", "200", "--curve-bootstrap", "100"])


def test_studies_that_differ_only_in_how_runs_compute_pool_their_runs(tmp_path, capsys):
    """A second sweep into one folder with --tweak-compile (how a run computes, not what)
    pools with the first: the TD3 cells keep their plain labels (a report's --reference
    td3@... still names them). That an option that changes what is computed still splits:
    test_two_studies_in_one_folder_are_both_reported_and_never_pooled."""
    from rt.deep import planning
    from rt.deep.commands import sweep as sweep_cmd
    from rt.deep.config import RUN_ONLY

    assert set(RUN_ONLY) <= set(records.HOW_IT_RUNS)
    out = tmp_path / "o"
    for gamma, extra, best in ((0.9, "", 5.0), (0.8, " --tweak-compile", 9.0)):
        cfg = sweep_cmd.Config(grid=(f"gamma={gamma}", "method=td3"), seeds=("0",),
                               out=str(out), train_args="--env Hopper-v5" + extra)
        s, out_ = sweep_cmd.load(cfg)
        planned = planning.plan(s, out_)
        make_run(planned[0].run_dir, gamma=gamma, seed=0, last=best)
        planning.write_study(s, planned, out_, sweep_cmd.command_line(cfg))
    found = records.collect([out])
    assert sorted((r.method, r.gamma) for r in found) == [("td3", 0.8), ("td3", 0.9)]
    assert "tweak_compile: how a run computes, not what" in capsys.readouterr().err


def test_an_interim_report_scores_every_run_at_the_step(tmp_path, capsys):
    """--at-step S (the 300k table of 1M-step runs that go on): a run that has an evaluation
    at S is scored by it whether or not it has finished (its final.json ignored), its best
    by the max of its evaluations up to S (a later, higher one ignored); a run without one is
    listed, not scored; the report says it is interim, and its command keeps --at-step."""
    root = tmp_path / "s"
    steps = (1000, 2000, 3000)
    make_run(root / "td3-s0", gamma=0.9, seed=0, steps=steps, returns=[5.0, 3.0, 9.0],
             last=100.0)                                         # finished: final.json ignored
    make_run(root / "td3-s1", gamma=0.9, seed=1, steps=steps, returns=[1.0, 4.0, 50.0])
    make_run(root / "td3-s2", gamma=0.9, seed=2, steps=(1000,), returns=[7.0])  # not at 2000
    found = records.at_step(records.collect([root]), 2000)
    by_seed = {r.seed: r for r in found}
    assert [by_seed[k].last for k in (0, 1)] == [3.0, 4.0]
    assert [by_seed[k].best for k in (0, 1)] == [5.0, 4.0]
    assert by_seed[0].final["last"]["episodes"] == 10 and by_seed[0].final["best"]["step"] == 1000
    assert by_seed[2].status == "no evaluation at 2000" and not by_seed[2].finished
    assert all(r.steps.max() <= 2000 for r in found)  # the curves stop at S
    out = tmp_path / "o"
    assert main(["deep", "report", str(root), "--out", str(out), "--at-step", "2000",
                 "--bootstrap", "200", "--curve-bootstrap", "100"]) == 0
    md = (out / "report.md").read_text()
    assert md.splitlines()[1] == "# Reward tweaking: scores at step 2000 (interim)"
    assert "--at-step 2000 -->" in md.splitlines()[0]
    assert "| Hopper-v5 | td3 | 0.9 | 10.0 | 2 | 1 | 3.5 ± 0.7 |" in md
    assert "no evaluation at 2000" in md and "final re-evaluation's fresh episodes" not in md
    assert "(2 runs), whether or not" in md and "deterministic episodes: 10)" in md
    with pytest.raises(ValueError, match="has an evaluation at step 5000"):
        main(["deep", "report", str(root), "--out", str(out), "--at-step", "5000"])
    with pytest.raises(ValueError, match="at_step=-1"):
        main(["deep", "report", str(root), "--out", str(out), "--at-step", "-1"])
    capsys.readouterr()
