"""The study scripts behind docs/results.md: studies/testbed_study.py (outcomes, tables) and
studies/frozen_runs.py (fresh agents on a study's frozen r~)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from rt.config import flatten
from rt.deep import runs
from rt.deep.envs import PUDDLE_ID, PUDDLE_TRAP_ID
from rt.deep.presets import method_of
from rt.deep.report import iqm_ci
from rt.deep.train import TrainConfig, train
from tests.test_train import TINY

torch.set_num_threads(1)
STUDIES = Path(__file__).resolve().parents[1] / "studies"


def script(name: str):
    spec = importlib.util.spec_from_file_location(name, STUDIES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fake_run(folder: Path, seed: int, last: float, length: float, returns: list[float],
             env: str = PUDDLE_TRAP_ID, **opts) -> Path:
    """A finished run folder with a given final "last" evaluation and evaluation returns."""
    d = folder / f"run-{opts.get('alive_bonus', 0)}-s{seed}"
    d.mkdir(parents=True)
    runs.write_config(d, TrainConfig.flat(env=env, gamma=0.5, seed=seed, tweak=False, **opts))
    runs.write_evals(d, [{"step": 2000.0 * (i + 1), "return_mean": r}
                         for i, r in enumerate(returns)])
    runs.write_json(d / runs.FINAL, {"best": {"mean": max(returns)},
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
        runs.write_json(d / runs.FINAL, {"best": {"mean": -5.0, "std": 0.0, "length": 8.0,
                                                  "distance": 0.0, "step": 2000},
                                         "last": {"mean": -5.0, "std": 0.0, "length": 8.0,
                                                  "distance": 0.0}})
    rows = hs.gather([str(tmp_path / "hop")], 2000)
    (line,) = hs.mixed_precision(rows)
    assert line.startswith("td3 pools runs of different precisions") and "seeds 1: " in line
    assert hs.mixed_precision([r for r in rows if r["seed"] == 0]) == []
    assert hs.main([str(tmp_path / "hop"), "--at", "2000"]) == 0
    assert f"> warning: {line}" in capsys.readouterr().out


def test_frozen_runs_train_fresh_agents_on_the_source_r_tilde(tmp_path, capsys):
    fr = script("frozen_runs")
    study, out = tmp_path / "study", tmp_path / "frozen"
    src = train(TrainConfig.flat(**{**TINY, "total_steps": 400}, seed=1,
                                 run_dir=str(study / "rt-g0.9-s1")))
    train(TrainConfig.flat(**{**TINY, "total_steps": 400, "tweak": False}, seed=1,
                           run_dir=str(study / "td3-g0.9-s1")))  # not a source: no r~
    assert fr.main([str(study), "--out", str(out), "--agent-seeds", "0", "2"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["ContinuousPuddle-v0-frozen-last-g0.9-r1-s0",
                     "ContinuousPuddle-v0-frozen-last-g0.9-r1-s2"]
    source = TrainConfig.from_saved(runs.read_config(src))
    for name, seed in zip(names, (0, 2), strict=True):
        cfg = TrainConfig.from_saved(runs.read_config(out / name))
        assert (cfg.tweak, cfg.reward_from, cfg.reward_from_which, cfg.seed) == \
            (False, str(src), "last", seed)
        assert (cfg.env, cfg.gamma, cfg.total_steps, cfg.td3.hidden) == \
            (source.env, source.gamma, source.total_steps, source.td3.hidden)
        assert method_of(flatten(cfg)) == "frozen-last"
        # the r~ it was paid, stored with its last policy, is the source's last r~
        frozen = runs.load(out / name / runs.LAST)["tweaker"]
        want = runs.load(src / runs.LAST)["tweaker"]
        assert frozen.keys() == want.keys()
        assert all(torch.equal(frozen[k], want[k]) for k in want)
        from rt.deep import load_run

        paid, obs = load_run(out / name, "last").reward, np.zeros((3, 2), np.float32)
        np.testing.assert_array_equal(paid(obs, np.arange(3)),
                                      load_run(src, "last").reward(obs, np.arange(3)))
    stamp = (out / names[0] / runs.FINAL).stat().st_mtime_ns
    capsys.readouterr()
    assert fr.main([str(study), "--out", str(out), "--agent-seeds", "0"]) == 0
    assert "done" in capsys.readouterr().out  # finished: not trained again
    assert (out / names[0] / runs.FINAL).stat().st_mtime_ns == stamp
    assert fr.main([str(study), "--out", str(out), "--method", "rt-calibrated"]) == 1
    [short] = fr.plan(study, "rt", "", None, None, [0], "last", out, total_steps=200,
                      final_episodes=3)
    assert short.total_steps == 200 and short.run.run_dir.endswith("-r1-s0-steps200")
    assert short.run.final_episodes == 3
    assert math.isfinite(runs.read_json(out / names[1] / runs.FINAL)["last"]["mean"])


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
        runs.write_config(d, TrainConfig.flat(env=PUDDLE_ID, gamma=0.5, seed=seed, tweak=False,
                                              total_steps=4000, **opts))
        runs.write_evals(d, [{"step": 2000.0, "return_mean": -50.0, "episode_length": 100.0,
                              "forward_distance": 0.0},
                             {"step": 4000.0, "return_mean": -9.0 - seed,
                              "episode_length": 7.0, "forward_distance": 1.5}])
        runs.write_json(d / runs.FINAL, {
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
    assert "| td3 | 1 | 4k | -5.0 ± 0.5, 6, 2.50 m (4k) | -7.0 ± 0.0, 50, 3.00 m | " \
           "-10.0, 7, 1.50 m |" in hs.per_run(rows, 4000)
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
