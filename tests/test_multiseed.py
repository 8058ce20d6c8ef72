"""Many seeds in one process (rt.deep.multiseed): the stacked TD3 step is each agent's step,
a K-seed run is reproducible, writes single-run folders, resumes after a kill, and refuses
what it cannot vectorize."""

import copy
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from rt.deep import checkpoints, run_files, runs
from rt.deep.buffer import Batch
from rt.deep.config import TD3Config, TrainConfig
from rt.deep.multiseed import StackedTD3, check_stackable, seed_run_dirs, train_seeds
from rt.deep.td3 import TD3Agent
from rt.deep.train import train
from tests.conftest import TINY

torch.set_num_threads(1)

#: :data:`tests.conftest.RUN`, checkpointed every 150 steps.
RUN = {**TINY, "checkpoint_every": 150}


def seed_cfgs(tmp_path, name, seeds=(0, 1, 2), **changes):
    return [TrainConfig.flat(**{**RUN, **changes}, seed=s,
                             run_dir=str(tmp_path / name / "x-s{seed}")) for s in seeds]


def params_of(agent):
    state = agent.get_state()
    return {f"{n}.{k}": v for n in ("actor", "critic", "actor_target", "critic_target")
            for k, v in state[n].items()}


def test_the_stacked_step_is_each_agents_own_step():
    """Three agents updated by StackedTD3 and copies of them updated one by one by
    TD3Agent.update on the same batches and noise end equal up to float rounding, with and
    without the actor step; a seed's reward reaches only its own critic."""
    K, B, d, k = 3, 16, 4, 2
    agents = []
    for s in range(K):
        torch.manual_seed(s)
        agents.append(TD3Agent(d, k, TD3Config(hidden=(8, 8))))
    singles = [copy.deepcopy(a) for a in agents]
    stack = StackedTD3(agents)
    g = torch.Generator().manual_seed(7)
    for it in range(6):
        obs, nxt = torch.randn(K, B, d, generator=g), torch.randn(K, B, d, generator=g)
        act = torch.rand(K, B, k, generator=g) * 2 - 1
        rew, nd = torch.randn(K, B, generator=g), (torch.rand(K, B, generator=g) > 0.1).float()
        gens = [torch.Generator().manual_seed(100 * it + i) for i in range(K)]
        noise = torch.stack([(torch.randn(B, k, generator=gn) * 0.2).clamp(-0.5, 0.5)
                             for gn in gens])
        actor_step = it % 2 == 1
        stats = stack.update(obs, act, rew, nxt, nd, noise, 0.9, actor_step)
        for i, a in enumerate(singles):
            gen = torch.Generator().manual_seed(100 * it + i)
            st = a.update(Batch(obs[i], act[i], rew[i], nxt[i], nd[i]), 0.9,
                          update_actor=actor_step, generator=gen)
            assert stats[i]["critic_loss"] == pytest.approx(st["critic_loss"], rel=1e-5)
    for a, b in zip(agents, singles, strict=True):
        pa, pb = params_of(a), params_of(b)
        for key in pa:
            torch.testing.assert_close(pa[key], pb[key], rtol=1e-5, atol=1e-6, msg=key)
        assert a.actor_opt.step == b.actor_opt.step == 3
        assert a.critic_opt.step == b.critic_opt.step == 6
    # the agents' own tensors are views of the stacks: acting reads the stacked weights
    obs = torch.randn(K, d).numpy()
    for i, a in enumerate(agents):
        torch.testing.assert_close(torch.from_numpy(stack.act(obs)[i]),
                                   torch.from_numpy(a.act(obs[i])), rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """An uninterrupted 3-seed run (seeds 0-2), shared by the tests that compare with it."""
    root = tmp_path_factory.mktemp("full")
    return root, train_seeds(seed_cfgs(root, "a"))


def test_a_k_seed_run_is_reproducible_and_writes_single_run_folders(full, tmp_path):
    root, a = full
    b = train_seeds(seed_cfgs(tmp_path, "b"))
    assert [p.name for p in a] == ["x-s0", "x-s1", "x-s2"]
    for pa, pb, seed in zip(a, b, (0, 1, 2), strict=True):
        assert (pa / runs.EVALS).read_text() == (pb / runs.EVALS).read_text()
        assert (pa / runs.FINAL).read_text() == (pb / runs.FINAL).read_text()
        saved = run_files.read_config(pa)
        assert TrainConfig.from_saved(saved) == TrainConfig.flat(
            **RUN, seed=seed, run_dir=str(root / "a" / f"x-s{seed}"))  # a single run's
        checkpoints.load(pa / runs.CHECKPOINT)  # checksummed, loadable
        assert not (pa / runs.LOCK).exists()
    # the seeds are different runs, not one run three times
    assert len({(p / runs.EVALS).read_text() for p in a}) == 3


def test_k_seed_runs_follow_single_runs_until_rounding_separates_them(tmp_path):
    """Same draws, same initial weights: before learning the runs are identical (random
    actions from the same rng); 20 updates later the parameters agree to float rounding."""
    cut = RUN["start_steps"] + 20
    cfgs = seed_cfgs(tmp_path, "k", seeds=(3, 4), checkpoint_every=cut)
    train_seeds(cfgs, stop_at=cut + 1)
    for c in cfgs:
        single = TrainConfig.flat(**{**RUN, "checkpoint_every": cut}, seed=c.seed,
                                  run_dir=str(tmp_path / f"single-{c.seed}"))
        train(single, stop_at=cut + 1)
        mine = checkpoints.load(tmp_path / "k" / f"x-s{c.seed}" / runs.CHECKPOINT)
        ref = checkpoints.load(tmp_path / f"single-{c.seed}" / runs.CHECKPOINT)
        assert mine["step"] == ref["step"] == cut
        assert torch.equal(mine["buffer"]["obs"][:RUN["start_steps"]],
                           ref["buffer"]["obs"][:RUN["start_steps"]])
        for net in ("actor", "critic"):
            for key, v in ref["td3"][net].items():
                torch.testing.assert_close(mine["td3"][net][key], v, rtol=1e-4, atol=1e-5)


def test_resume_gives_the_uninterrupted_k_seed_run_even_when_seeds_were_saved_apart(
        full, tmp_path):
    """A stop mid-run, and a kill between the seeds' checkpoint writes (seed 0 one interval
    behind the others): --resume continues every seed to the uninterrupted numbers."""
    _, uninterrupted = full
    cfgs = seed_cfgs(tmp_path, "cut")
    train_seeds(cfgs, stop_at=500)  # checkpoints at 150, 300, 450
    s0 = tmp_path / "cut" / "x-s0"
    os.replace(s0 / runs.PREVIOUS, s0 / runs.CHECKPOINT)  # seed 0 back at 300
    assert checkpoints.load(s0 / runs.CHECKPOINT)["step"] == 300
    resumed = train_seeds([c.replace(resume=True) for c in cfgs])
    for pf, pr in zip(uninterrupted, resumed, strict=True):
        assert (pr / runs.EVALS).read_text() == (pf / runs.EVALS).read_text()
        assert (pr / runs.FINAL).read_text() == (pf / runs.FINAL).read_text()


def test_resume_after_kill_9_of_the_process(full, tmp_path):
    _, uninterrupted = full
    argv = [sys.executable, "-m", "rt.cli", "deep", "train"]
    for k, v in RUN.items():
        flag = "--" + k.replace("_", "-")
        if isinstance(v, bool):
            argv.append(flag if v else "--no-" + flag[2:])
        elif isinstance(v, tuple):
            argv += [flag, *map(str, v)]
        else:
            argv += [flag, str(v)]
    argv += ["--seeds", "0-2", "--run-dir", str(tmp_path / "kill" / "x-s{seed}")]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpts = [tmp_path / "kill" / f"x-s{s}" / runs.CHECKPOINT for s in (0, 1, 2)]
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if all(p.exists() and checkpoints.load(p)["step"] >= 300 for p in ckpts):
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before the kill"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "kill" / "x-s0" / runs.FINAL).exists()
    rc = subprocess.run([*argv, "--resume"], capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    for s, pf in zip((0, 1, 2), uninterrupted, strict=True):
        pr = tmp_path / "kill" / f"x-s{s}"
        assert (pr / runs.FINAL).read_text() == (pf / runs.FINAL).read_text()
        timing = json.loads((pr / runs.TIMING).read_text())
        assert timing["steps"] == RUN["total_steps"] and timing["seeds_in_process"] == 3


@pytest.mark.parametrize("change, match", [
    (dict(td3_compile=True), "td3_compile=True"),
    (dict(td3_precision="bf16"), "td3_precision='bf16'"),
])
def test_refuses_what_it_cannot_vectorize(tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        train_seeds(seed_cfgs(tmp_path, "r", **change))
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_refuses_seeds_that_differ_or_repeat_or_share_a_folder(tmp_path):
    a, b = seed_cfgs(tmp_path, "r", seeds=(0, 1))
    with pytest.raises(ValueError, match="gamma: 0.9 for seed 0 but 0.5 for seed 1"):
        check_stackable([a, b.replace(gamma=0.5)])
    with pytest.raises(ValueError, match="seed 0 twice"):
        check_stackable([a, a])
    with pytest.raises(ValueError, match="has no {seed}"):
        seed_run_dirs([a.replace(run_dir="runs/x"), b.replace(run_dir="runs/x")])
    from rt.cli import main

    with pytest.raises(ValueError, match="seed=3 and seeds='0-1'"):
        main(["deep", "train", "--seed", "3", "--seeds", "0-1"])


def test_a_fresh_k_seed_run_refuses_a_folder_that_holds_a_run_before_writing(tmp_path):
    cfgs = seed_cfgs(tmp_path, "r", seeds=(0, 1))
    train(cfgs[1].replace(run_dir=str(tmp_path / "r" / "x-s1"), total_steps=100))
    with pytest.raises(runs.RunFolderError, match="x-s1"):
        train_seeds(cfgs)
    assert not (tmp_path / "r" / "x-s0").exists()


def test_the_stacked_testbed_cells_agree_with_single_runs_in_distribution():
    """The committed check of docs/results.md ("Many seeds in one process"): the 10-seed
    cells of studies/results/testbed-stacked (one process per cell) against the same cells
    of the testbed study (one process per seed): the last policies' IQMs have overlapping
    95% bootstrap CIs and a two-sided Mann-Whitney test does not separate them (p > 0.05).
    Regenerate: rt deep sweep --study studies/testbed-stacked.toml --stack-seeds."""
    from pathlib import Path

    from scipy.stats import mannwhitneyu

    from rt.deep.stats import iqm_ci

    root = Path(__file__).resolve().parents[1] / "studies" / "results"
    for method in ("td3", "rt"):
        last = {}
        for study in ("testbed", "testbed-stacked"):
            folders = [root / study / f"ContinuousPuddle-v0-{method}-g0.5-s{s}" for s in range(10)]
            last[study] = [run_files.read_final(f / runs.FINAL)["last"]["mean"] for f in folders]
        (_, lo1, hi1), (_, lo2, hi2) = (iqm_ci(last[s], reps=5000, seed=0)
                                        for s in ("testbed", "testbed-stacked"))
        assert lo1 <= hi2 and lo2 <= hi1, (method, last)
        a, b = last["testbed"], last["testbed-stacked"]
        if a != b:
            assert mannwhitneyu(a, b, alternative="two-sided").pvalue > 0.05, (method, last)
        single, stacked = (TrainConfig.from_saved(run_files.read_config(
            root / study / f"ContinuousPuddle-v0-{method}-g0.5-s0")).replace(run_dir="")
            for study in ("testbed", "testbed-stacked"))
        assert single == stacked  # the same runs, but for how they were computed
