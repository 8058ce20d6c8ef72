"""The study scripts behind docs/results.md: studies/testbed_study.py (outcomes, tables)
and studies/tweak_budget.py (the tweaker-budget study: FLOPs per step, the selection rule,
its tables); fresh agents on a study's frozen r~ are a sweep axis (tests/test_sweep.py)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rt.deep import checkpoints, records, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_ID, PUDDLE_TRAP_ID
from rt.deep.stats import iqm_ci
from tests.conftest import TINY

torch.set_num_threads(1)
STUDIES = Path(__file__).resolve().parents[1] / "studies"


def script(name: str):
    spec = importlib.util.spec_from_file_location(name, STUDIES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # (dataclasses of a module look it up there)
    spec.loader.exec_module(module)
    return module


def fake_run(folder: Path, seed: int, last: float, length: float, returns: list[float],
             env: str = PUDDLE_TRAP_ID, **opts) -> Path:
    """A finished run folder with a given final "last" evaluation and evaluation returns."""
    d = folder / f"run-{opts.get('alive_bonus', 0)}-s{seed}"
    d.mkdir(parents=True)
    run_files.write_config(d, TrainConfig.flat(env=env, gamma=0.5, seed=seed, tweak=False, **opts))
    run_files.write_evals(d, [{"step": 2000.0 * (i + 1), "return_mean": r}
                              for i, r in enumerate(returns)])
    run_files.write_json(d / runs.FINAL, {"best": {"mean": max(returns)},
                                          "last": {"mean": last, "length": length}})
    return d


def test_outcomes_and_tables_of_the_testbed_study(tmp_path):
    tb = script("testbed_study")
    fake_run(tmp_path, 0, -60.0, 2, [-100.0, -60.0])             # into the trap
    fake_run(tmp_path, 1, -5.0, 8, [-100.0, -50.0, -5.0])        # the goal, at step 6000
    fake_run(tmp_path, 2, -50.0, 100, [-50.0, -50.0])            # the puddle: neither
    fake_run(tmp_path, 3, -49.5, 100, [-49.5], alive_bonus=1.0)  # the goal, late (absorbing)
    cells = tb.collect([str(tmp_path)])
    td3 = sorted(cells[(PUDDLE_TRAP_ID, 0.5, "td3")], key=lambda r: r["seed"])
    assert [(r["goal"], r["trap"]) for r in td3] == [(False, True), (True, False),
                                                     (False, False)]
    assert [r["steps"] for r in td3] == [4000.0, 6000.0, 4000.0]  # never: the last step
    assert cells[(PUDDLE_TRAP_ID, 0.5, "alive-bonus")][0]["goal"]
    fake_run(tmp_path, 4, -50.0, 100, [-50.0], alive_bonus=-1.0)  # the time-cost control
    assert [r["seed"] for r in tb.collect([str(tmp_path)])[
        (PUDDLE_TRAP_ID, 0.5, "td3, r -1 per step")]] == [4]
    fake_run(tmp_path / "abl", 4, -50.0, 100, [-50.0], alive_bonus=-1.0, reward_scale=0.5)
    assert (PUDDLE_TRAP_ID, 0.5, "constant-cost reward_scale=0.5") in \
        tb.collect([str(tmp_path / "abl")])  # an ablation: nearest preset and what differs
    text = tb.overview(cells, PUDDLE_TRAP_ID, reps=200)
    iqm = iqm_ci([-60.0, -5.0, -50.0], reps=200, seed=0)
    row = next(line for line in text.splitlines() if line.startswith("| td3 |"))
    assert f"{iqm[0]:.1f} [{iqm[1]:.1f}, {iqm[2]:.1f}]; goal 1/3, trap 1/3" in row
    assert text.index("| td3 |") < text.index("| alive-bonus |")  # the documented order
    detail = tb.detail(cells, PUDDLE_TRAP_ID, 0.5, reps=200)
    assert "| td3 | 3 |" in detail and "| 1/3 | 1/3 |" in detail
    fake_run(tmp_path / "again", 1, -5.0, 8, [-5.0])
    with pytest.raises(ValueError, match="a seed twice"):
        tb.collect([str(tmp_path), str(tmp_path / "again")])


def test_study_tables_warn_when_a_cell_pools_precisions(tmp_path, capsys):
    """A cell whose seeds computed in different precisions (here td3_precision; ``auto``
    options resolve per machine) is named above the testbed and Hopper tables."""
    tb, hs = script("testbed_study"), script("hopper_study")
    fake_run(tmp_path / "tb", 0, -5.0, 8, [-5.0])
    fake_run(tmp_path / "tb", 1, -5.0, 8, [-5.0])
    assert tb.mixed_precision(tb.collect([str(tmp_path / "tb")])) == []
    fake_run(tmp_path / "tb", 2, -5.0, 8, [-5.0], td3_precision="bf16")
    (line,) = tb.mixed_precision(tb.collect([str(tmp_path / "tb")]))
    assert line.startswith("ContinuousPuddleTrap-v0 gamma=0.5 td3 pools runs of different "
                           "precisions")
    assert "seeds 0, 1: td3_precision=fp32" in line and "seeds 2: td3_precision=bf16" in line
    assert tb.main([str(tmp_path / "tb"), "--reps", "200"]) == 0
    assert f"> warning: {line}" in capsys.readouterr().out
    for seed, prec in ((0, "fp32"), (1, "bf16")):
        d = fake_run(tmp_path / "hop", seed, -5.0, 8, [-5.0], td3_precision=prec)
        run_files.write_json(d / runs.FINAL, {"best": {"mean": -5.0, "std": 0.0, "length": 8.0,
                                                       "distance": 0.0, "step": 2000},
                                              "last": {"mean": -5.0, "std": 0.0, "length": 8.0,
                                                       "distance": 0.0}})
    rows = hs.gather([str(tmp_path / "hop")], 2000)
    (line,) = hs.mixed_precision(rows)
    assert line.startswith("td3 pools runs of different precisions") and "seeds 1: " in line
    assert hs.mixed_precision([r for r in rows if r["seed"] == 0]) == []
    assert hs.main([str(tmp_path / "hop"), "--at", "2000"]) == 0
    assert f"> warning: {line}" in capsys.readouterr().out


def test_testbed_study_reads_a_frozen_run_as_frozen_last(tmp_path):
    tb = script("testbed_study")
    fake_run(tmp_path, 0, -5.0, 8, [-5.0], env=PUDDLE_ID, reward_from="elsewhere",
             reward_from_which="last")
    fake_run(tmp_path, 1, -79.0, 60, [-79.0], env=PUDDLE_ID)  # a long detour to the goal
    cells = tb.collect([str(tmp_path)])
    assert sorted(cells) == [(PUDDLE_ID, 0.5, "frozen-last"), (PUDDLE_ID, 0.5, "td3")]
    assert not cells[(PUDDLE_ID, 0.5, "td3")][0]["trap"]  # the base env has no trap


def test_hopper_study_reads_length_and_distance(tmp_path, capsys):
    """Stays up / travels from the last policy's length and distance (T = 100 here), the
    periodic evaluation at --at, a seed given twice refused, the files of --out."""
    hs = script("hopper_study")

    def run(name, seed, length, distance, **opts):
        d = tmp_path / "study" / name
        d.mkdir(parents=True)
        run_files.write_config(d, TrainConfig.flat(env=PUDDLE_ID, gamma=0.5, seed=seed, tweak=False,
                                                   total_steps=4000, **opts))
        run_files.write_evals(d, [{"step": 2000.0, "return_mean": -50.0, "episode_length": 100.0,
                                   "forward_distance": 0.0},
                                  {"step": 4000.0, "return_mean": -9.0 - seed,
                                   "episode_length": 7.0, "forward_distance": 1.5}])
        run_files.write_json(d / runs.FINAL, {
            "best": {"mean": -5.0, "std": 0.5, "length": 6.0, "distance": 2.5, "step": 4000},
            "last": {"mean": -6.0 - seed, "std": 0.0, "length": length,
                     "distance": distance}})

    run("a", 0, 100.0, 0.1)                   # up the whole episode, no travel
    run("b", 1, 50.0, 3.0)                    # falls, travels
    run("c", 0, 99.0, 2.0, alive_bonus=1.0)   # 99% of T counts as up; 2 m as travel
    rows = hs.gather([str(tmp_path / "study")], 4000)
    assert [(r["method"], r["seed"]) for r in rows] == [("td3", 0), ("td3", 1),
                                                        ("alive-bonus", 0)]
    assert [hs.outcome(r, 100, 2.0) for r in rows] == [(True, False), (False, True),
                                                       (True, True)]
    assert rows[1]["at"] == {"return_mean": -10.0, "episode_length": 7.0,
                             "forward_distance": 1.5}
    assert math.isnan(hs.gather([str(tmp_path / "study")], 3000)[0]["at"]["return_mean"])
    table = hs.per_method(rows, 4000, 2.0, {PUDDLE_ID: 100})
    td3 = next(line for line in table.splitlines() if line.startswith("| td3 |"))
    assert td3.startswith("| td3 | 2 | -6.5 [-7.0, -6.0] | 75 [50, 100] |")
    assert "| 1/2 | 1/2 |" in td3 and td3.endswith("| -9.5 [-10.0, -9.0] |")
    # the last policy first, then the best checkpoint (optimistic)
    assert "| td3 | 1 | 4k | -7.0 ± 0.0, 50, 3.00 m | -5.0 ± 0.5, 6, 2.50 m (4k) | " \
           "-10.0, 7, 1.50 m |" in hs.per_run(rows, 4000)
    assert "| best checkpoint (optimistic): return |" in table
    # the figure: the report's IQM curves of return, length and distance, bands labelled
    fig = hs.figure(rows, reps=200)
    ret, length, distance = fig.axes[:3]
    assert [a.get_ylabel().split("\n")[0] for a in (ret, length, distance)] == [
        "evaluation return", "episode length", "forward distance (m)"]
    td3 = "td3: IQM, 95% bootstrap CI over 2 seeds"
    line = next(ln for ln in length.get_lines() if ln.get_label() == td3)
    np.testing.assert_allclose(line.get_ydata(), [100.0, 7.0])
    assert td3 in [c.get_label() for c in length.collections]
    import matplotlib.pyplot as plt

    plt.close(fig)
    assert hs.main([str(tmp_path / "study"), "--at", "4000", "--out", str(tmp_path / "o")]) == 0
    md = (tmp_path / "o" / "hopper_study.md").read_text()
    assert md.startswith("<!-- regenerate with: python studies/hopper_study.py ")
    assert "--at 4000" in md and (tmp_path / "o" / "hopper_study.png").stat().st_size > 0
    run("e", 1, 100.0, 0.0, reward_from="studies/x/rt-s0")  # fresh agents on two r~'s:
    run("f", 1, 100.0, 0.0, reward_from="studies/x/rt-s1")  # the same seed, two runs
    frozen = [r for r in hs.gather([str(tmp_path / "study")], 4000) if r["source"]]
    assert [(r["method"], r["seed"], r["source"]) for r in frozen] == \
        [("frozen-best", 1, "rt-s0"), ("frozen-best", 1, "rt-s1")]
    assert "| frozen-best | 1 (r~ of rt-s1) | 4k |" in hs.per_run(frozen, 4000)
    run("d", 1, 100.0, 0.0)  # td3 seed 1 again
    with pytest.raises(ValueError, match="seed 1 twice"):
        hs.gather([str(tmp_path / "study")], 4000)


def test_hopper_study_interim_reads_every_run_at_the_step_finished_or_not(tmp_path, capsys):
    """--upto S (the 300k table of the 1M-step runs, which then go on): a run still training
    counts as one that finished, each read at its evaluation at S and its best evaluation up
    to S (a later, better evaluation ignored); a run that has not reached S is left out;
    stays up / travels from the evaluation at S (T = 100 here)."""
    hs = script("hopper_study")

    def run(name, seed, evals, final=False):
        d = tmp_path / "study" / name
        d.mkdir(parents=True)
        run_files.write_config(d, TrainConfig.flat(env=PUDDLE_ID, gamma=0.5, seed=seed,
                                                   tweak=False, total_steps=8000))
        run_files.write_evals(d, [{"step": float(k), "return_mean": r, "episode_length": n,
                                   "forward_distance": x} for k, r, n, x in evals])
        if final:
            run_files.write_json(d / runs.FINAL, {"best": {"mean": 0.0}, "last": {"mean": 0.0}})

    run("a", 0, [(2000, -30.0, 100.0, 0.5), (4000, -20.0, 100.0, 2.5),
                 (6000, -1.0, 5.0, 9.0)])                        # training, past S
    run("b", 1, [(2000, -8.0, 20.0, 3.0), (4000, -40.0, 60.0, 1.0),
                 (6000, -2.0, 5.0, 9.0), (8000, -3.0, 5.0, 9.0)], final=True)
    run("c", 2, [(2000, -9.0, 100.0, 0.0)])                      # not at S yet
    rows = hs.gather_upto([str(tmp_path / "study")], 4000)
    assert [(r["seed"], r["reached"], r["finished"]) for r in rows] == [(0, 6000, False),
                                                                        (1, 8000, True)]
    assert rows[0]["at"] == {"return_mean": -20.0, "episode_length": 100.0,
                             "forward_distance": 2.5}
    assert rows[0]["best"]["step"] == 4000 and rows[1]["best"] == {
        "return_mean": -8.0, "episode_length": 20.0, "forward_distance": 3.0, "step": 2000}
    assert [r["step"] for r in rows[1]["record"].evals] == [2000, 4000]  # the figure's
    method, per_run = hs.interim_tables(rows, 4000, 2.0, {PUDDLE_ID: 100})
    td3 = next(line for line in method.splitlines() if line.startswith("| td3 |"))
    assert td3 == ("| td3 | 2 | -30.0 [-40.0, -20.0] | 80 [60, 100] | 1.75 [1.00, 2.50] | "
                   "1/2 | 1/2 | -14.0 [-20.0, -8.0] | 2.75 [2.50, 3.00] |")
    assert "| td3 | 1 | 8k (finished) | -40.0, 60, 1.00 m (10) | -8.0, 20, 3.00 m (2k) |" \
        in per_run
    assert hs.main([str(tmp_path / "study"), "--upto", "4000"]) == 0
    assert "--upto 4000 -->" in capsys.readouterr().out
    assert hs.main([str(tmp_path / "study"), "--upto", "3000"]) == 1


@pytest.mark.parametrize("standardize", [False, True])
@pytest.mark.parametrize("combine", ["replace", "add"])
def test_r_tilde_diagnostics_mean_as_used_matches_reward_as_used(standardize, combine):
    """The "r~ as used" row is the batch mean of rt.deep.tweaker.reward_as_used itself."""
    from rt.deep.tweaker import reward_as_used

    diag = script("r_tilde_diagnostics")
    g = torch.Generator().manual_seed(3)
    r_tilde, r = 5.0 + 3.0 * torch.randn(64, generator=g), torch.randn(64, generator=g) - 1.0
    beta = 0.5 if combine == "add" else 1.0  # beta weighs r~ only with "add"
    cfg = TrainConfig.flat(env=PUDDLE_ID, tweak=True, tweak_standardize=standardize,
                           tweak_combine=combine, tweak_beta=beta)
    used, _ = reward_as_used(r_tilde.double(), r.double(), combine=combine, beta=beta,
                             standardize=standardize)
    row = {"r_tilde_mean": float(r_tilde.double().mean()), "r_mean": float(r.double().mean())}
    assert diag.used_mean(row, cfg) == pytest.approx(float(used.mean()), abs=1e-9)


def test_carry_unfinished_keeps_and_restores_a_checkpoint_byte_for_byte(tmp_path):
    """studies/carry_unfinished.sh: the parts of an unfinished run's checkpoint join back into
    the same bytes; a finished run is left alone; a damaged part is refused, not restored."""
    import subprocess

    def carry(mode: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(STUDIES / "carry_unfinished.sh"), mode],
                              env={"PATH": "/usr/bin:/bin", "RESULTS": str(tmp_path)},
                              capture_output=True, text=True)

    run, done = tmp_path / "study" / "run-s0", tmp_path / "study" / "run-s1"
    run.mkdir(parents=True)
    done.mkdir()
    data = np.random.default_rng(0).bytes(20 * 2**20 + 123)  # three parts of 8 MiB
    (run / runs.CHECKPOINT).write_bytes(data)
    (done / runs.CHECKPOINT).write_bytes(b"finished")
    (done / runs.FINAL).write_text("{}")
    assert carry("keep").returncode == 0
    assert len(list(run.glob("carry.checkpoint.part-*"))) == 3
    assert not list(done.glob("carry.*"))
    (run / runs.CHECKPOINT).unlink()  # what the next machine lacks: the ignored files
    assert carry("restore").returncode == 0
    assert (run / runs.CHECKPOINT).read_bytes() == data and not list(run.glob("carry.*"))
    assert carry("keep").returncode == 0
    (run / runs.CHECKPOINT).unlink()
    part = run / "carry.checkpoint.part-ab"
    part.write_bytes(b"x" + part.read_bytes()[1:])
    bad = carry("restore")
    assert bad.returncode == 1 and "does not match" in bad.stderr
    assert not (run / runs.CHECKPOINT).exists()


def test_carry_unfinished_refuses_to_keep_a_run_still_training(tmp_path):
    """keep while a trainer holds a run's lock (the parts would miss its later checkpoints):
    exit 1 naming the run, nothing split, not even the idle runs; once released, kept."""
    import subprocess

    def keep() -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(STUDIES / "carry_unfinished.sh"), "keep"],
                              env={"PATH": "/usr/bin:/bin", "RESULTS": str(tmp_path)},
                              capture_output=True, text=True)

    busy, idle = tmp_path / "study" / "run-s0", tmp_path / "study" / "run-s1"
    for d in (busy, idle):
        d.mkdir(parents=True)
        (d / runs.CHECKPOINT).write_bytes(b"state")
    (idle / runs.LOCK).write_text("1")  # a lock file left by a trainer that exited
    lock = runs.RunLock(busy).acquire()
    try:
        refused = keep()
    finally:
        lock.release()
    assert refused.returncode == 1 and f"{busy} is still training" in refused.stderr
    assert not list(tmp_path.glob("study/*/carry.*"))
    kept = keep()
    assert kept.returncode == 0 and "kept 2 unfinished runs" in kept.stdout


# ---------------------------------------------------------------- studies/tweak_budget.py
def test_tweak_budget_flops_per_step_by_hand_and_the_study_grid():
    """FLOPs per env step against a hand computation; the tweaker's input width is the one
    rt/deep/train.py builds (the puddle's x, y and remaining time); the script's grid is that
    of studies/tweak-budget.toml and studies/tweak_budget.sh, and its nominal ratios the
    script's comment (1/30, 1/10, 1/4, 1)."""
    import re

    from rt.deep.study import load_study_file
    from rt.deep.train import Trainer

    tb = script("tweak_budget")
    # MLP 3-256-256-256-1: 6 (3*256 + 256*256 + 256*256 + 256*1) = 6 * 132096 = 792576
    assert tb.flops_per_step(2_424_114, 3, (256, 256, 256), 20_000) == \
        pytest.approx(2_424_114 * 792_576 / 20_000)
    assert tb.flops_per_step(1000, 5, (4,), 10) == pytest.approx(1000 * 6 * (5 * 4 + 4) / 10)
    assert math.isnan(tb.flops_per_step(math.nan, 3, (256,), 10))
    for env in (PUDDLE_ID, PUDDLE_TRAP_ID):
        cfg = TrainConfig.flat(**{**TINY, "env": env})
        trainer = Trainer(cfg, Path("unused"))
        assert tb.tweaker_inputs(env, "finite") == 3 == trainer.tweaker.net[0].in_features
    assert tb.PAPER == tb.Budget(4, 0, 256, 100, (256, 256, 256))
    study = load_study_file(STUDIES / "tweak-budget.toml")
    assert tuple(study["grid"]["env"]) == tb.ENVS
    assert tuple(study["grid"]["method"]) == tb.METHODS
    assert study["seeds"] == f"0-{tb.SEEDS - 1}"
    loop = re.search(r"all=\(((?:\"[\dx ]+\" ?)+)\)",
                     (STUDIES / "tweak_budget.sh").read_text()).group(1)
    points = []
    for p in re.findall(r"\"([^\"]+)\"", loop):
        every, sub, *width = p.split()
        hidden = tuple(map(int, width[0].split("x"))) if width else tb.PAPER.hidden
        points.append((int(every), int(sub), hidden))
    # the same points (the script runs them in its own order: 1/30 and the paper's first)
    assert sorted((b.every, b.subsample, b.hidden) for b in tb.POINTS) == sorted(points)
    assert len(points) == len(set(points))
    # 64-64: 6 (3*64 + 64*64 + 64) = 26112 FLOPs a row; 128-128: 6 * 16896 = 101376
    assert [tb.nominal_ratio(b) for b in tb.POINTS] == pytest.approx(
        [1 / 30, 1 / 10, 1 / 4, 1, 26_112 / 792_576, 101_376 / 792_576])
    assert tb.nominal_ratio(tb.PAPER._replace(segments=128, hidden=(256,))) == \
        pytest.approx(0.5 * (6 * (3 * 256 + 256)) / 792_576)


def _cell(tb, n=10, iqm=-5.0, lo=-6.0, hi=-4.0, accuracy=0.95):
    return tb.Cell(n=n, flops=1.0, steps_per_second=math.nan, timed=0, accuracy=accuracy,
                   accuracy_min=accuracy, accuracy_max=accuracy, accuracy_constant=0.9,
                   x_correlation=0.5, goal=n, trap=0, iqm=iqm, lo=lo, hi=hi)


def test_tweak_budget_selection_rule_on_synthetic_cells():
    """The cheapest point equal to the paper's everywhere is chosen: one 2 points less
    accurate in one cell is not, nor one whose IQM leaves the paper's CI (or the paper's
    IQM its CI); a cell short of seeds leaves it undecided ("none yet") and is named."""
    import functools

    tb = script("tweak_budget")
    p12, p4, p25 = tb.POINTS[:3]
    w64 = tb.POINTS[4]
    # the four data points (the width points, cheaper than 1/10, are judged below)
    choose = functools.partial(tb.choose, budgets=tb.POINTS[:4])
    cells = {(env, m, b): _cell(tb) for env in tb.ENVS for m in tb.METHODS
             for b in (tb.PAPER, p12, p4, p25)}
    trap = (PUDDLE_TRAP_ID, "rt-calibrated-paper")
    cells[(*trap, p12)] = _cell(tb, accuracy=0.93)   # 2 points lower: not the same r~
    cells[(*trap, p4)] = _cell(tb, accuracy=0.941)   # 0.9 points lower: within 1 point
    sel = choose(cells)
    assert sel.chosen == p4 and sel.missing == ()
    assert [(b, v) for b, v, _ in sel.verdicts] == [(p12, "fails"), (p4, "chosen")]
    (why,) = sel.verdicts[0][2]
    assert why.startswith("ContinuousPuddleTrap-v0 rt-calibrated-paper: median held-out "
                          "accuracy 0.930, -2.0 points")
    cells[(*trap, p4)] = _cell(tb, iqm=-3.5, lo=-3.9, hi=-3.0)  # IQM outside [-6, -4]
    assert choose(cells).chosen == p25
    assert tb.differences(_cell(tb, iqm=-4.5, lo=-4.6, hi=-4.4), _cell(tb)) == \
        ["the paper's IQM -5.0 outside its CI [-4.6, -4.4]"]
    assert tb.differences(_cell(tb, iqm=-4.0, accuracy=0.96), _cell(tb)) == []  # closed
    assert len(tb.differences(_cell(tb, accuracy=0.97), _cell(tb))) == 1  # 2 points more
    # the secondary analysis: more accurate is no difference, less accurate still is
    assert tb.differences(_cell(tb, accuracy=0.97), _cell(tb), one_sided=True) == []
    assert len(tb.differences(_cell(tb, accuracy=0.93), _cell(tb), one_sided=True)) == 1
    cells[(*trap, p4)] = _cell(tb, accuracy=0.941)
    cells[(PUDDLE_ID, "rt", p4)] = _cell(tb, n=9)   # a seed short: undecided
    sel = choose(cells)
    assert sel.chosen is None
    assert [(b, v) for b, v, _ in sel.verdicts] == [(p12, "fails"), (p4, "undecided")]
    assert sel.missing == ((p4, PUDDLE_ID, "rt", 9),)
    del cells[(PUDDLE_ID, "rt", tb.PAPER)]           # the paper point missing: 0 seeds
    assert choose(cells).missing[-1] == (tb.PAPER, PUDDLE_ID, "rt", 0)
    text = tb.selection_text(choose(cells))
    assert "Chosen: **none yet**." in text and "ContinuousPuddle-v0 rt 9/10" in text
    assert choose({}).chosen is None and len(choose({}).missing) == 4 * 3 * 2
    # with the width points: 64-64, the cheapest, is undecided without its cells, so
    # nothing dearer is chosen; once its cells equal the paper's it is chosen
    cells[(PUDDLE_ID, "rt", tb.PAPER)] = _cell(tb)
    cells[(PUDDLE_ID, "rt", p4)] = _cell(tb, accuracy=0.941)
    assert choose(cells).chosen == p4
    sel = tb.choose(cells)
    assert sel.chosen is None and sel.verdicts[0][:2] == (w64, "undecided")
    cells.update({(env, m, w64): _cell(tb) for env in tb.ENVS for m in tb.METHODS})
    assert tb.choose(cells).chosen == w64
    assert len(tb.choose({}).missing) == len(tb.POINTS) * 3 * 2


def _budget_run(folder: Path, env: str, method: str, every: int, subsample: int, seed: int,
                last: float, length: float, accuracy: float, rows: int,
                steps_per_second: float | None, x_sign: float) -> Path:
    """A finished tweaking run: config, evals.csv with the ranking diagnostics, final.json
    with tweak_rows, timing.json (unless None) and a last_actor.pt whose r~ is x_sign * x."""
    from rt.deep.envs import make_env
    from rt.deep.load import policy_file
    from rt.deep.nets import Actor
    from rt.deep.presets import get_preset
    from rt.deep.tweaker import RewardTweaker

    d = folder / f"{method}-e{every}-m{subsample}-s{seed}"
    d.mkdir(parents=True)
    cfg = TrainConfig.flat(**get_preset(method), env=env, gamma=0.5, seed=seed,
                           total_steps=20_000, hidden=(16, 16), tweak_every=every,
                           tweak_subsample=subsample)
    run_files.write_config(d, cfg)
    run_files.write_evals(d, [{"step": 20_000.0, "return_mean": last, "rank_accuracy": accuracy,
                               "rank_accuracy_constant": 0.8}])
    run_files.write_json(d / runs.FINAL, {"best": {"mean": last}, "tweak_rows": rows,
                                          "last": {"mean": last, "length": length}})
    if steps_per_second is not None:
        run_files.write_json(d / runs.TIMING, {"train_seconds": 20_000 / steps_per_second,
                                               "steps": 20_000,
                                               "steps_per_second": steps_per_second})
    net = RewardTweaker(3)  # r~(s) = x_sign * relu(relu(relu(x))) = x_sign * x for x > 0
    with torch.no_grad():
        for layer in net.net[::2]:
            layer.weight.zero_()
            layer.bias.zero_()
            layer.weight[0, 0] = 1.0
        net.net[-1].weight[0, 0] = x_sign
    e = make_env(env, "finite")
    payload = policy_file(Actor(3, 2, (16, 16)).state_dict(), net.state_dict(), 20_000, last,
                          None, env=checkpoints.env_record(env, "finite", e))
    e.close()
    checkpoints.save_atomic(payload, d / runs.LAST)
    return d


def test_tweak_budget_script_on_a_fake_study(tmp_path, capsys):
    """The script's Markdown on a fake study (trap env, rt, the paper's point and 4 x 10, 3
    seeds each) holds the numbers computed here by hand; it writes the .md and .png."""
    tb = script("tweak_budget")
    study = tmp_path / "study"
    paper = [(-5.0, 8, 0.90, 2_000_000, 100.0), (-5.0, 8, 0.95, 2_200_000, 120.0),
             (-60.0, 2, 0.97, 2_400_000, None)]                  # seed 2 in the trap
    cheap = [(-5.0, 8, 0.93, 200_000, 300.0), (-50.0, 100, 0.94, 220_000, 310.0),
             (-5.0, 8, 0.96, 240_000, 320.0)]                    # seed 1 in the puddle
    for seed, (last, length, acc, rows, sps) in enumerate(paper):
        _budget_run(study, PUDDLE_TRAP_ID, "rt", 4, 0, seed, last, length, acc, rows, sps, 1.0)
    for seed, (last, length, acc, rows, sps) in enumerate(cheap):
        _budget_run(study, PUDDLE_TRAP_ID, "rt", 4, 10, seed, last, length, acc, rows, sps,
                    -1.0)
    out = tmp_path / "fig"
    assert tb.main([str(study), "--out", str(out), "--reps", "200"]) == 0
    md = capsys.readouterr().out
    assert md == (out / "tweak_budget.md").read_text() + "\n"  # print adds one newline
    assert (out / "tweak_budget.png").stat().st_size > 0
    assert md.startswith(f"<!-- regenerate with: python studies/tweak_budget.py {study} "
                         f"--out {out} --reps 200 -->")
    rows = {line.split(" | ")[2]: line for line in md.splitlines()
            if line.startswith("| rt | 4 |")}
    assert set(rows) == {"all", "10"}
    # FLOPs per step: mean tweak_rows (2.2e6, 2.2e5) * 792576 / 20000 = 87.2 M, 8.72 M
    i_p = iqm_ci([-5.0, -5.0, -60.0], reps=200, seed=0)
    i_c = iqm_ci([-5.0, -50.0, -5.0], reps=200, seed=0)
    assert rows["all"] == ("| rt | 4 | all | 3 | 87.2 M | 1 | 110 (2/3) | "
                           "0.950 [0.900, 0.970] | 0.800 | +0.0 | 1.00 | 2/3 | 1/3 | "
                           f"{i_p[0]:.1f} [{i_p[1]:.1f}, {i_p[2]:.1f}] |")
    assert rows["10"] == ("| rt | 4 | 10 | 3 | 8.72 M | 0.1 (1/10) | 310 | "
                          "0.940 [0.930, 0.960] | 0.800 | -1.0 | -1.00 | 2/3 | 0/3 | "
                          f"{i_c[0]:.1f} [{i_c[1]:.1f}, {i_c[2]:.1f}] |")
    assert md.index("| rt | 4 | all |") < md.index("| rt | 4 | 10 |")  # the paper's first
    assert "Chosen: **none yet**." in md
    assert "- every 4, subsample 10: ContinuousPuddle-v0 rt 0/10" in md
    assert "ContinuousPuddleTrap-v0 rt 3/10" in md
    cells = tb.collect([str(study)])
    assert {r["seed"] for r in cells[(PUDDLE_TRAP_ID, "rt", tb.PAPER)]} == {0, 1, 2}
    _budget_run(tmp_path / "again", PUDDLE_TRAP_ID, "rt", 4, 0, 1, -5.0, 8, 0.9, 1, None, 1.0)
    with pytest.raises(ValueError, match="a seed twice"):
        tb.collect([str(study), str(tmp_path / "again")])


def test_tweak_budget_steps_per_second_is_the_processes(tmp_path):
    """A K-seed process (--stack-seeds) shares its wall time among its K runs: the study's
    steps/s column is the process's, K times each run's; a single run's is its own."""
    tb = script("tweak_budget")
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "timing.json").write_text('{"steps_per_second": 120.0}')
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "timing.json").write_text(
        '{"steps_per_second": 12.5, "seeds_in_process": 10}')
    assert tb.steps_per_second(tmp_path / "one") == 120.0
    assert tb.steps_per_second(tmp_path / "k") == 125.0
    assert math.isnan(tb.steps_per_second(tmp_path / "none"))


def test_tweak_budget_accuracy_noise_reading_aid():
    """The permutation p of the accuracy difference is 1 for identical seeds and small for
    well-separated ones; an identical budget never fails the 1-point check when the paper
    cell's seeds agree, and often when they spread over several points."""
    tb = script("tweak_budget")
    spread = tuple(np.linspace(0.92, 0.98, 10))
    paper = tb.Cell(**{**_cell(tb).__dict__, "accuracies": spread})
    same = tb.Cell(**{**_cell(tb).__dict__, "accuracies": spread})
    p, fail = tb.permutation_p(same, paper, reps=4000), tb.identical_fail_rate(paper, reps=4000)
    assert p == pytest.approx(1.0) and 0.2 < fail < 0.9
    apart = tb.Cell(**{**_cell(tb).__dict__, "accuracies": tuple(np.array(spread) - 0.1),
                       "accuracy": float(np.median(spread)) - 0.1})
    paper = tb.Cell(**{**paper.__dict__, "accuracy": float(np.median(spread))})
    assert tb.permutation_p(apart, paper, reps=4000) < 0.01
    tight = tb.Cell(**{**_cell(tb).__dict__, "accuracies": (0.95,) * 10})
    assert tb.identical_fail_rate(tight, reps=4000) == 0.0
    assert all(math.isnan(v) for v in (tb.permutation_p(_cell(tb), paper),
                                        tb.permutation_p(paper, _cell(tb)),
                                        tb.identical_fail_rate(_cell(tb))))
    text = tb.noise_text({(PUDDLE_ID, "rt", tb.PAPER): paper, (PUDDLE_ID, "rt", tb.POINTS[0]):
                          apart})
    assert "ContinuousPuddle-v0 rt: an identical budget fails with probability" in text
    assert "-10.0 points" in text


# ----------------------------------------------------------------- studies/mujoco.sh
def test_mujoco_queues_start_stop_and_lose_nothing(tmp_path):
    """studies/mujoco.sh with two tiny queues (long puddle sweeps in place of the MuJoCo
    ones): start runs both in the background and refuses a second start; stop SIGTERMs
    their process groups, waits until every training has checkpointed and exited, and
    carries the unfinished checkpoints in parts; status then names each run stopped with
    its progress. The cycle every session ends with, on the real studies."""
    import contextlib
    import os
    import signal
    import subprocess
    import time

    script = str(STUDIES / "mujoco.sh")
    train = "--env rt/ContinuousPuddle-v0 --total-steps 10000000 --checkpoint-every 500"
    queue = ("rt deep sweep --grid method=td3 --seeds 0 --train-args '{}' --out {} "
             "--jobs 1")
    env = {**os.environ, "RESULTS": str(tmp_path), "STOP_WAIT": "120",
           # a list, as the real queue b: its bash stays the sweep's parent
           "QUEUE_A": queue.format(train, tmp_path / "a") + " && true",
           "QUEUE_B": queue.format(train, tmp_path / "b")}

    def mujoco(mode: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", script, mode], env=env, capture_output=True,
                              text=True, timeout=900)

    started = mujoco("start")
    assert started.returncode == 0, started.stderr
    dirs = [tmp_path / q / "td3-g0.99-s0" for q in ("a", "b")]
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # both trainings running (their locks held)
            status = mujoco("status").stdout
            if status.count("training  ") == 2:
                break
            time.sleep(1)
        assert status.count("training  ") == 2, status
        again = mujoco("start")
        assert again.returncode == 1 and "queue a is running" in again.stderr
    finally:
        stopped = mujoco("stop")
        for q in ("a", "b"):  # nothing outlives the test, even when stop failed
            with contextlib.suppress(OSError, ValueError):
                os.killpg(int((tmp_path / ".queues" / f"{q}.pid").read_text()),
                          signal.SIGKILL)
    assert stopped.returncode == 0, stopped.stderr
    assert "kept 2 unfinished runs" in stopped.stdout
    for d in dirs:
        assert not (d / runs.FINAL).exists()
        assert list(d.glob("carry.checkpoint.part-*")) and (d / runs.CARRIED).exists()
        assert checkpoints.load(d / runs.CHECKPOINT)["step"] > 0
    status = mujoco("status").stdout
    assert "queue a: not running" in status and "queue b: not running" in status
    assert status.count("stopped  ") == 2


@pytest.mark.parametrize("code, calls", [(0, 15), (3, 15), (1, 1), (130, 1)])
def test_swimmer_script_goes_on_past_a_shared_run_and_stops_on_anything_else(tmp_path, code,
                                                                             calls):
    """PART=rt of studies/swimmer.sh, with a stand-in `rt` that exits with ``code``: a sweep
    that skipped a run the other queue trains (exit 3) goes on to the next of the 15 sweeps
    (10 seeds at 0.99, 5 at 0.97 / 0.9), as a clean one does; a failure (1) or SIGTERM (130)
    ends the script with that code."""
    import subprocess

    log = tmp_path / "calls"
    fake = tmp_path / "bin" / "rt"
    fake.parent.mkdir()
    fake.write_text(f'#!/bin/sh\necho "$*" >> {log}\nexit {code}\n')
    fake.chmod(0o755)
    done = subprocess.run(["bash", str(STUDIES / "swimmer.sh")], capture_output=True,
                          text=True, env={"PATH": f"{fake.parent}:/usr/bin:/bin",
                                          "PART": "rt", "JOBS": "1"})
    assert done.returncode == (0 if code in (0, 3) else code)
    lines = log.read_text().splitlines()
    assert len(lines) == calls
    assert lines[0] == ("deep sweep --study studies/swimmer.toml --grid "
                        "method=rt,rt-calibrated-paper gamma=0.99 --seeds 0 --jobs 1")
    if calls == 15:
        assert lines[-1].endswith("--grid method=td3,rt gamma=0.97,0.9 --seeds 4 --jobs 1")


def test_matched_bonus_is_the_critics_mean_excess_over_r_from_the_warmup_on(tmp_path, capsys):
    """r_tilde_diagnostics.matched_bonus (the constant c of TD3 on r + c, the rule of
    studies/hopper-1m.toml): the mean over the runs' evaluation rows from tweak_warmup on of
    the critic's reward minus r on the batch; rows before the warm-up, or without the
    means, are left out; a standardized r~ (rt-calibrated) has no excess."""
    diag = script("r_tilde_diagnostics")

    def run(name, seed, rows, **opts):
        d = tmp_path / "s" / name
        d.mkdir(parents=True)
        run_files.write_config(d, TrainConfig.flat(env=PUDDLE_ID, gamma=0.5, seed=seed,
                                                   tweak=True, tweak_warmup=2000, **opts))
        run_files.write_evals(d, [{"step": float(k), "return_mean": 0.0, "r_tilde_mean": a,
                                   "r_mean": b} for k, a, b in rows])
        run_files.write_json(d / runs.FINAL, {"best": {"mean": 0.0}, "last": {"mean": 0.0}})
        return d

    nan = float("nan")
    run("rt-s0", 0, [(1000, 99.0, 0.0), (2000, 12.0, 2.0), (3000, 14.0, 1.0)])
    run("rt-s1", 1, [(2000, nan, 1.0), (3000, 7.0, 1.0)])
    run("cal-s0", 0, [(2000, 50.0, 1.0)], tweak_standardize=True)
    found = records.collect([tmp_path / "s"])
    rt = [r for r in found if r.method == "rt"]
    assert diag.matched_bonus(rt) == (pytest.approx((10.0 + 13.0 + 6.0) / 3), 2, 3)
    assert diag.matched_bonus([r for r in found if r.path.name == "cal-s0"])[0] == 0.0
    with pytest.raises(ValueError, match="no matched bonus"):
        diag.matched_bonus([r for r in rt if r.seed == 1][:0])
    diag.main([str(tmp_path / "s"), "--bonus", "rt"])
    assert "c = 9.667 (mean of the critic's reward minus r on the TD3 batch over 3 " \
        "evaluations of 2 runs" in capsys.readouterr().out
