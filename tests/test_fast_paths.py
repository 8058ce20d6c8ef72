"""Fast deep paths (the tweaker's bf16 option, td3's options, rt.deep.cpu) against references.

* fp32 fast tweaker update == reference ``tweaker_update`` bit for bit (same pairs, same
  parameters after several steps) on variable-length segments from a real replay buffer.
* bf16 tweaker: loss within 1e-2 relative and gradient cosine > 0.99 of fp32; the same
  held-out ranking accuracy (within 0.03) as fp32 training on a synthetic ranking task.
* bf16 tweaker compiled (``compile=True``): the same bf16 tolerances and held-out accuracy.
* TD3 (:class:`rt.deep.td3.TD3Agent`, stacked twin critic) against the per-network oracle
  ``tests/td3_reference.py`` (the earlier two-critic agent, ``loss.backward()`` and two
  ``torch.optim.Adam``): the same seeded initialisation; fp32 eager within 1e-5 after 8
  steps with terminal transitions, a tweaked reward and delayed actor updates, also
  continuing from an oracle checkpoint in the earlier layout (``set_state`` converts it);
  the compiled step equals the eager one (same tolerance); bf16 (eager and compiled)
  gradients have cosine > 0.99 with fp32's.
* Resume: ``get_state`` -> ``torch.save`` / ``torch.load(weights_only=True)`` ->
  ``set_state`` continues bit for bit (fp32, bf16; compiled: in place); wired into
  training, a killed and resumed bf16 run ends with the uninterrupted run's numbers.
"""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from rt.deep import checkpoints, runs
from rt.deep.buffer import Batch, EpisodeReplayBuffer, Segments
from rt.deep.commands.migrate import legacy_td3_state
from rt.deep.config import TD3Config, TrainConfig
from rt.deep.cpu import has_amx_bf16, resolve_precision, setup_cpu, tune_allocator
from rt.deep.nets import TwinCritic, stacked_mlp
from rt.deep.rows import auto_bucket, bucket_rows
from rt.deep.td3 import TD3Agent
from rt.deep.train import train
from rt.deep.tweaker import (
    RewardTweaker,
    evaluate_on_segments,
    ranking_loss,
    tweaker_update,
)
from tests import td3_reference as oracle
from tests.conftest import TINY

pytestmark = pytest.mark.deep

OBS, ACT, T = 12, 3, 60


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    setup_cpu(1)
    yield
    torch.set_num_threads(old)


def _buffer(seed: int, n: int = 3000) -> EpisodeReplayBuffer:
    """Random episodes of random lengths (1..T) with time feature; reward depends on obs."""
    rng = np.random.default_rng(seed)
    buf = EpisodeReplayBuffer(OBS, ACT, n, time_feature=True, time_limit=T)
    t = 0
    length = int(rng.integers(1, T + 1))
    for _ in range(n):
        obs = rng.standard_normal(OBS).astype(np.float32)
        obs[-1] = (T - t) / T
        nxt = rng.standard_normal(OBS).astype(np.float32)
        reward = float(obs[0] + 0.5 * obs[1])
        t += 1
        end = t >= length
        buf.add(obs, rng.uniform(-1, 1, ACT), reward, nxt, terminated=end, episode_end=end)
        if end:
            t, length = 0, int(rng.integers(1, T + 1))
    return buf


def _params(m: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in m.parameters()]


# ---------------------------------------------------------------------- cpu.py
def test_precision_resolution_and_validation():
    assert resolve_precision("fp32") == "fp32"
    assert resolve_precision("bf16") == "bf16"
    assert resolve_precision("auto") == ("bf16" if has_amx_bf16() else "fp32")
    with pytest.raises(ValueError, match="precision='fp16'"):
        resolve_precision("fp16")
    with pytest.raises(ValueError, match="mmap_threshold"):
        tune_allocator(mmap_threshold=0)
    with pytest.raises(ValueError, match="threads=0"):
        setup_cpu(0)


def test_buckets():
    assert auto_bucket(25600) == 1024
    assert auto_bucket(6400) == 256
    assert auto_bucket(1) == 256
    assert bucket_rows(25600, 1024) == 25600
    assert bucket_rows(25601, 1024) == 26624
    assert bucket_rows(7, 1) == 7
    with pytest.raises(ValueError, match="bucket=0"):
        bucket_rows(5, 0)


# ---------------------------------------------------------------------- tweaker
def _loss_and_grad(tw: RewardTweaker, segs: Segments, precision: str, bucket=None,
                   compile=False):
    tw.zero_grad(set_to_none=True)
    g = torch.Generator().manual_seed(3)
    r = evaluate_on_segments(tw, segs, precision=precision, bucket=bucket, compile=compile)
    loss, _ = ranking_loss(r, segs.reward, segs.mask, 0.95, 2048, g)
    loss.backward()
    return loss.item(), torch.cat([p.grad.reshape(-1) for p in tw.parameters()]), r.detach()


@pytest.mark.parametrize("compile", [False, True])
def test_bf16_tweaker_close_to_fp32(compile):
    buf = _buffer(1)
    segs = buf.sample_segments(64, 60, np.random.default_rng(2))
    torch.manual_seed(1)
    tw = RewardTweaker(OBS)
    l32, g32, r32 = _loss_and_grad(tw, segs, "fp32")
    assert torch.equal(r32, evaluate_on_segments(tw, segs).detach())
    l16, g16, r16 = _loss_and_grad(tw, segs, "bf16", compile=compile)
    assert abs(l16 - l32) <= 1e-2 * abs(l32)
    cos = torch.nn.functional.cosine_similarity(g16, g32, dim=0).item()
    assert cos > 0.99, cos
    assert r16.dtype == torch.float32
    assert torch.all(r16[~segs.mask] == 0)
    # padding rows change nothing beyond kernel rounding: bucket 1 vs the default bucket
    _, _, r16_nopad = _loss_and_grad(tw, segs, "bf16", bucket=1, compile=compile)
    torch.testing.assert_close(r16, r16_nopad, rtol=2e-2, atol=2e-3)


def test_bf16_training_reaches_fp32_heldout_accuracy():
    """Synthetic ranking task: r = s_0 + 0.5 s_1; train from one init in fp32 and bf16."""
    buf_train, buf_test = _buffer(2), _buffer(3)
    rng_test = np.random.default_rng(9)
    test_segs = buf_test.sample_segments(128, 30, rng_test)
    torch.manual_seed(2)
    init = RewardTweaker(OBS, hidden=(64, 64))
    acc = {}
    for prec, compile in (("fp32", False), ("bf16", False), ("bf16", True)):
        tw = copy.deepcopy(init)
        opt = torch.optim.Adam(tw.parameters(), lr=3e-3)
        g, rng = torch.Generator().manual_seed(4), np.random.default_rng(4)
        for _ in range(60):
            segs = buf_train.sample_segments(32, 30, rng)
            tweaker_update(tw, opt, segs, 0.95, 1024, g, precision=prec, bucket=256,
                                compile=compile)
        with torch.no_grad():
            r = evaluate_on_segments(tw, test_segs)
        _, st = ranking_loss(r, test_segs.reward, test_segs.mask, 0.95, 4096,
                             torch.Generator().manual_seed(11))
        acc[prec + ("-compiled" if compile else "")] = st.accuracy
    assert acc["fp32"] > 0.85, acc
    assert abs(acc["bf16"] - acc["fp32"]) <= 0.03, acc
    assert abs(acc["bf16-compiled"] - acc["fp32"]) <= 0.03, acc


# ---------------------------------------------------------------------- TD3
def _batch(rng: np.random.Generator, B: int = 64) -> Batch:
    f = lambda *s: torch.from_numpy(rng.standard_normal(s).astype(np.float32))  # noqa: E731
    return Batch(obs=f(B, OBS), action=torch.from_numpy(rng.uniform(-1, 1, (B, ACT)).astype(
        np.float32)), reward=f(B), next_obs=f(B, OBS),
        not_done=torch.from_numpy((rng.uniform(size=B) > 0.2).astype(np.float32)))


def _oracle(seed: int, hidden=(256, 256)) -> oracle.TD3Agent:
    torch.manual_seed(seed)
    return oracle.TD3Agent(OBS, ACT, oracle.TD3Config(hidden=hidden))


def _from_oracle(ref: oracle.TD3Agent, **options) -> TD3Agent:
    """A TD3Agent in the oracle's state, through the earlier checkpoint layout on disk
    (converted as ``rt deep migrate`` does)."""
    agent = TD3Agent(OBS, ACT, TD3Config(hidden=ref.cfg.hidden, **options))
    agent.set_state(legacy_td3_state(_save_load(oracle.legacy_checkpoint(ref))))
    return agent


def _save_load(d: dict) -> dict:
    buf = io.BytesIO()
    torch.save(d, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def _assert_states_close(got: dict, want: dict, tol: float = 1e-5, exact: bool = False):
    assert got.keys() == want.keys()
    for net in ("actor", "critic", "actor_target", "critic_target"):
        assert got[net].keys() == want[net].keys()
        for k, v in want[net].items():
            if exact:
                assert torch.equal(got[net][k], v), (net, k)
            else:
                torch.testing.assert_close(got[net][k], v, rtol=tol, atol=tol, msg=f"{net}.{k}")
    for opt in ("actor_opt", "critic_opt"):
        assert got[opt]["step"] == want[opt]["step"], opt
        for m in ("exp_avg", "exp_avg_sq"):
            for k, v in want[opt][m].items():
                if exact:
                    assert torch.equal(got[opt][m][k], v), (opt, m, k)
                else:
                    torch.testing.assert_close(got[opt][m][k], v, rtol=1e-4, atol=1e-9,
                                               msg=f"{opt}.{m}.{k}")


def _oracle_state(ref: oracle.TD3Agent) -> dict:
    return _from_oracle(ref).get_state()


def _tweaked(b: Batch, k: int) -> torch.Tensor | None:
    return b.reward.tanh() if k % 3 == 0 else None  # r~(s_t) in place of r_t


def _run_both(ref: oracle.TD3Agent, agent: TD3Agent, steps: int, seed: int, n0: int = 0,
              rel: float = 1e-5):
    rng = np.random.default_rng(seed)
    g_r, g_a = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    for k in range(n0, n0 + steps):
        b = _batch(rng)
        info_r = oracle.td3_update(ref, b, 0.97, _tweaked(b, k), update_actor=k % 2 == 1,
                                   generator=g_r)
        info_a = agent.update(b, 0.97, _tweaked(b, k), update_actor=k % 2 == 1, generator=g_a)
        assert info_r.keys() == info_a.keys()
        for key in info_r:
            assert info_a[key] == pytest.approx(info_r[key], rel=rel, abs=1e-6), (k, key)
    assert torch.equal(g_r.get_state(), g_a.get_state())  # the same random draws


def _run(agent: TD3Agent, steps: int, seed: int, n0: int = 0,
         gen: torch.Generator | None = None) -> list[dict]:
    rng = np.random.default_rng(seed + n0)
    gen = torch.Generator().manual_seed(seed) if gen is None else gen
    out = []
    for k in range(n0, n0 + steps):
        b = _batch(rng)
        out.append(agent.update(b, 0.97, _tweaked(b, k), update_actor=k % 2 == 1,
                                generator=gen))
    return out


def test_twin_critic_equals_two_critics():
    ref = _oracle(3)
    agent = _from_oracle(ref)
    obs, act = torch.randn(17, OBS), torch.rand(17, ACT) * 2 - 1
    q = agent.q_values(obs, act)
    q1, q2 = ref.critic(obs, act)
    assert q.shape == (2, 17)
    torch.testing.assert_close(q[0], q1, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(q[1], q2, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(agent.critic.q1(obs, act), q1, rtol=1e-6, atol=1e-6)
    c = agent.critic
    one = stacked_mlp([w[1] for w in c.weights], [b[1] for b in c.biases],
                      torch.cat([obs, act], -1))  # a single head: Q_2
    assert torch.equal(one[:, 0], q2) and torch.equal(q[1], q2)  # the same kernels
    fused = c(obs, act, fused=True)  # one baddbmm per layer for both heads
    torch.testing.assert_close(fused, q, rtol=1e-6, atol=1e-6)


def test_same_seed_same_initialisation_as_the_reference():
    """Created in the oracle's order (actor, Q_1, Q_2): a seed gives the earlier agent's nets."""
    ref = _oracle(11)
    torch.manual_seed(11)
    agent = TD3Agent(OBS, ACT)
    _assert_states_close(agent.get_state(), _oracle_state(ref), exact=True)
    assert isinstance(agent.critic, TwinCritic)
    assert [k for k in agent.actor.state_dict()] == [k for k in ref.actor.state_dict()]


def test_fp32_td3_equals_reference_over_steps():
    """fp32 eager is bit for bit the per-network TD3 (so earlier runs rerun identically)."""
    ref = _oracle(4)
    agent = _from_oracle(ref)
    _run_both(ref, agent, steps=12, seed=0)
    _assert_states_close(agent.get_state(), _oracle_state(ref), exact=True)


def test_exact_adam_is_torch_adam_bit_for_bit():
    from rt.deep.td3 import Adam

    torch.manual_seed(0)
    ps = [torch.randn(64, 5), torch.randn(64), torch.randn(2, 1, 64), torch.randn(2, 1)]
    theirs = [p.clone().requires_grad_() for p in ps]
    opt = torch.optim.Adam(theirs, lr=3e-4)
    mine = [p.clone() for p in ps]
    adam = Adam({str(i): t for i, t in enumerate(mine)}, 3e-4)
    fast = [p.clone() for p in ps]
    fast_adam = Adam({str(i): t for i, t in enumerate(fast)}, 3e-4, exact=False)
    for _ in range(30):
        g = [torch.randn_like(p) for p in ps]
        for t, gi in zip(theirs, g, strict=True):
            t.grad = gi.clone()
        opt.step()
        adam.advance()
        adam.apply(g)
        fast_adam.advance()
        fast_adam.apply(g)
    for a, b, c in zip(theirs, mine, fast, strict=True):
        assert torch.equal(a.detach(), b)
        torch.testing.assert_close(c, b, rtol=1e-6, atol=1e-8)  # the compilable form


def test_legacy_checkpoint_with_adam_state_continues_the_reference():
    """Oracle steps first (torch Adam state, step 3 / 1), then its checkpoint in the earlier
    layout is loaded into a TD3Agent: the next updates are the oracle's."""
    ref = _oracle(5)
    rng, g = np.random.default_rng(7), torch.Generator().manual_seed(7)
    for k in range(3):
        oracle.td3_update(ref, _batch(rng), 0.97, update_actor=k % 2 == 1, generator=g)
    agent = _from_oracle(ref)
    assert agent.get_state()["critic_opt"]["step"] == 3
    assert agent.get_state()["actor_opt"]["step"] == 1
    _run_both(ref, agent, steps=4, seed=1, n0=3)
    _assert_states_close(agent.get_state(), _oracle_state(ref))


def test_set_state_names_what_is_missing_or_mismatched():
    ref = _oracle(6, hidden=(16, 16))
    agent = TD3Agent(OBS, ACT, TD3Config(hidden=(16, 16)))
    before = agent.get_state()
    legacy = oracle.legacy_checkpoint(ref)
    bad = {"agent": {k: v for k, v in legacy["agent"].items() if k != "critic.q2.2.bias"},
           "agent_optim": legacy["agent_optim"]}
    with pytest.raises(ValueError, match="agent.critic.q2.2.bias"):
        legacy_td3_state(bad)
    with pytest.raises(ValueError, match="agent_optim"):
        legacy_td3_state({"agent": legacy["agent"]})
    with pytest.raises(ValueError, match="missing key 'actor'"):
        agent.set_state(legacy)  # the earlier layout itself: converted by rt deep migrate only
    with pytest.raises(ValueError, match="critic_target"):
        agent.set_state({k: v for k, v in before.items() if k != "critic_target"})
    wide = TD3Agent(OBS, ACT, TD3Config(hidden=(16, 32))).get_state()
    with pytest.raises(ValueError, match=r"actor.net.2.weight: shape \(32, 16\)"):
        agent.set_state(wide)
    with pytest.raises(ValueError, match="critic_opt: missing key 'step'"):
        agent.set_state({**before, "critic_opt": {"exp_avg": {}, "exp_avg_sq": {}}})
    _assert_states_close(agent.get_state(), before, exact=True)  # nothing half-loaded


@pytest.mark.parametrize("options", [dict(), dict(precision="bf16")], ids=["fp32", "bf16"])
def test_resume_continues_bit_for_bit(options):
    """get_state mid-run -> disk -> set_state of a fresh, differently initialised agent:
    the uninterrupted run's numbers and state, bit for bit."""
    torch.manual_seed(7)
    full = TD3Agent(OBS, ACT, TD3Config(**options))
    start = _save_load(full.get_state())
    g = torch.Generator().manual_seed(3)
    want = _run(full, 3, seed=3, gen=g) + _run(full, 3, seed=3, n0=3, gen=g)
    torch.manual_seed(99)
    first = TD3Agent(OBS, ACT, TD3Config(**options))
    first.set_state(start)
    g = torch.Generator().manual_seed(3)
    got = _run(first, 3, seed=3, gen=g)
    mid, g_state = _save_load(first.get_state()), g.get_state()
    torch.manual_seed(98)
    resumed = TD3Agent(OBS, ACT, TD3Config(**options))
    resumed.set_state(mid)
    g = torch.Generator()
    g.set_state(g_state)
    got += _run(resumed, 3, seed=3, n0=3, gen=g)
    assert got == want
    _assert_states_close(resumed.get_state(), full.get_state(), exact=True)


def test_compiled_td3_equals_eager_and_set_state_keeps_it_valid():
    """The torch.compile-d step (one graph per step kind, Adam inside) keeps the numbers of
    the eager step; set_state in place mid-run leaves the compiled step valid."""
    ref = _oracle(8, hidden=(32, 32))
    eager, comp = _from_oracle(ref), _from_oracle(ref, compile=True)
    g_e, g_c = torch.Generator().manual_seed(2), torch.Generator().manual_seed(2)
    info_e = _run(eager, 4, seed=2, gen=g_e)
    info_c = _run(comp, 4, seed=2, gen=g_c)
    for a, b in zip(info_e, info_c, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert b[key] == pytest.approx(a[key], rel=1e-5, abs=1e-6), key
    _assert_states_close(comp.get_state(), eager.get_state())
    # in place: rewind the compiled agent to a snapshot, run the same steps again
    snap, g_snap = comp.get_state(), g_c.get_state()
    first = _run(comp, 2, seed=2, n0=4, gen=g_c)
    end = comp.get_state()
    comp.set_state(snap)
    g_c.set_state(g_snap)
    assert _run(comp, 2, seed=2, n0=4, gen=g_c) == first
    _assert_states_close(comp.get_state(), end, exact=True)


@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_bf16_td3_close_to_fp32(compile):
    """One update from the same state: after Adam's first step ``exp_avg = (1 - beta1) g``,
    so the moments compare the gradients of bf16 and fp32."""
    ref = _oracle(6)
    b = _batch(np.random.default_rng(0), B=256)
    out = {}
    for prec in ("fp32", "bf16"):
        agent = _from_oracle(ref, precision=prec, compile=compile and prec == "bf16")
        info = agent.update(b, 0.99, update_actor=True, generator=torch.Generator().manual_seed(1))
        st = agent.get_state()
        out[prec] = (info, {opt: torch.cat([v.reshape(-1) for v in st[opt]["exp_avg"].values()])
                            for opt in ("actor_opt", "critic_opt")})
    for opt in ("actor_opt", "critic_opt"):
        cos = torch.nn.functional.cosine_similarity(out["bf16"][1][opt], out["fp32"][1][opt],
                                                    dim=0).item()
        assert cos > 0.99, (opt, cos)
    for key in ("critic_loss", "q1", "target"):
        assert out["bf16"][0][key] == pytest.approx(out["fp32"][0][key], rel=2e-2, abs=1e-3), key


# ---------------------------------------------------------------------- wired into training
#: :data:`tests.conftest.TINY` with 500 steps, r~ from 250 and a checkpoint at 250.
RUN = {**TINY, "total_steps": 500, "tweak_warmup": 250, "checkpoint_every": 250}


def test_bf16_resume_after_kill_gives_the_uninterrupted_numbers(tmp_path):
    """Checkpoints hold the whole TD3 state (``TD3Agent.get_state``): kill after the
    step-250 checkpoint, resume, end with the uninterrupted run's numbers bit for bit."""
    base = dict(RUN, seed=2, td3_precision="bf16")
    full = train(TrainConfig.flat(**base, run_dir=str(tmp_path / "full")))
    cfg = TrainConfig.flat(**base, run_dir=str(tmp_path / "killed"))
    train(cfg, stop_at=380)
    assert checkpoints.load(tmp_path / "killed" / runs.CHECKPOINT)["step"] == 250
    resumed = train(TrainConfig.flat(**base, run_dir=str(tmp_path / "killed"), resume=True))
    assert (resumed / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    a = checkpoints.load(full / runs.CHECKPOINT)["td3"]
    b = checkpoints.load(resumed / runs.CHECKPOINT)["td3"]
    _assert_states_close(b, a, exact=True)
    n_updates = RUN["total_steps"] - RUN["start_steps"]
    assert a["critic_opt"]["step"] == n_updates
    assert a["actor_opt"]["step"] == n_updates // 2


def test_train_config_td3_options_validation():
    with pytest.raises(ValueError, match="precision='fp16'"):
        TrainConfig.flat(td3_precision="fp16")
    with pytest.raises(ValueError, match="compile='yes'"):
        TrainConfig.flat(td3_compile="yes")
    assert TrainConfig.flat(td3_precision="bf16", td3_compile=True).td3 == TD3Config(
        precision="bf16", compile=True)


_WITHOUT_SB3 = """
import runpy, sys
class Hide:  # as if Stable-Baselines3 were not installed
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "stable_baselines3":
            raise ModuleNotFoundError(name)
sys.meta_path.insert(0, Hide())
import importlib.util
find_spec = importlib.util.find_spec
importlib.util.find_spec = lambda n, *a: None if n == "stable_baselines3" else find_spec(n, *a)
sys.argv = [sys.argv[1], *sys.argv[2:]]
sys.path.insert(0, "benchmarks")
runpy.run_path(sys.argv[0], run_name="__main__")
"""


@pytest.mark.parametrize("argv", [["benchmarks/deep.py", "--parts", "td3"],
                                  ["benchmarks/sb3_td3_hopper.py", "--steps", "1"]])
def test_benchmarks_without_sb3_say_how_to_install_it(argv):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", _WITHOUT_SB3, *argv], cwd=root,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert 'pip install -e ".[bench]"' in out.stderr
    assert "Traceback" not in out.stderr
