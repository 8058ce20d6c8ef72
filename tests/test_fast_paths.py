"""Fast deep paths (rt.deep.fast_tweaker, rt.deep.fast_td3, rt.deep.cpu) against the references.

* fp32 fast tweaker update == reference ``tweaker_update`` bit for bit (same pairs, same
  parameters after several steps) on variable-length segments from a real replay buffer.
* bf16 tweaker: loss within 1e-2 relative and gradient cosine > 0.99 of fp32; the same
  held-out ranking accuracy (within 0.03) as fp32 training on a synthetic ranking task.
* fp32 FastTD3 == reference ``td3_update`` (params within 1e-5 after 8 steps, with terminal
  transitions, a tweaked reward and delayed actor updates), including continuing from an
  agent that already has Adam state and writing everything back with ``sync_to_agent``;
  the same for the ``torch.compile``-d step.
* bf16 tweaker compiled (``compile=True``): the same bf16 tolerances and held-out accuracy.
* Wired into training (``TrainConfig.td3_impl="fused"``): a Trainer run tracks the
  reference Trainer within float rounding; a killed and resumed fused run ends bit for bit
  with the uninterrupted run's numbers, with complete Adam state in the checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from rt.deep import runs
from rt.deep.buffer import Batch, EpisodeReplayBuffer, Segments
from rt.deep.cpu import has_amx_bf16, resolve_precision, setup_cpu, tune_allocator
from rt.deep.envs import PUDDLE_ID
from rt.deep.fast_td3 import FastTD3, fused_q, stack_critic
from rt.deep.fast_tweaker import auto_bucket, bucket_rows, evaluate_packed, fast_tweaker_update
from rt.deep.td3 import TD3Agent, TD3Config, td3_update
from rt.deep.train import TrainConfig, Trainer, train
from rt.deep.tweaker import RewardTweaker, evaluate_on_segments, ranking_loss, tweaker_update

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
def test_fp32_fast_tweaker_equals_reference_exactly():
    buf = _buffer(0)
    torch.manual_seed(0)
    ref = RewardTweaker(OBS)
    fast = copy.deepcopy(ref)
    opt_r = torch.optim.Adam(ref.parameters(), lr=1e-3)
    opt_f = torch.optim.Adam(fast.parameters(), lr=1e-3)
    g_r, g_f = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    rng = np.random.default_rng(1)
    lengths = set()
    for _ in range(4):
        segs = buf.sample_segments(24, 40, rng)
        lengths |= set(segs.length.tolist())
        s_r = tweaker_update(ref, opt_r, segs, 0.9, 512, g_r)
        s_f = fast_tweaker_update(fast, opt_f, segs, 0.9, 512, g_f, precision="fp32")
        assert s_r == s_f
    assert len(lengths) > 3  # segments really had different lengths
    for a, b in zip(ref.parameters(), fast.parameters(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(g_r.get_state(), g_f.get_state())


def _loss_and_grad(tw: RewardTweaker, segs: Segments, precision: str, bucket=None,
                   compile=False):
    tw.zero_grad(set_to_none=True)
    g = torch.Generator().manual_seed(3)
    r = evaluate_packed(tw, segs, precision=precision, bucket=bucket, compile=compile)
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
            fast_tweaker_update(tw, opt, segs, 0.95, 1024, g, precision=prec, bucket=256,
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


def test_fused_q_equals_twin_critics():
    torch.manual_seed(3)
    agent = TD3Agent(OBS, ACT)
    sa = torch.randn(17, OBS + ACT)
    q = fused_q(stack_critic(agent.critic.q1, agent.critic.q2), sa)
    q1, q2 = agent.critic(sa[:, :OBS], sa[:, OBS:])
    torch.testing.assert_close(q[0], q1, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(q[1], q2, rtol=1e-6, atol=1e-6)


def _run_both(ref: TD3Agent, fast: FastTD3, steps: int, seed: int, n0: int = 0):
    rng = np.random.default_rng(seed)
    g_r, g_f = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    for k in range(n0, n0 + steps):
        b = _batch(rng)
        tweaked = b.reward.tanh() if k % 3 == 0 else None  # r~(s_t) in place of r_t
        info_r = td3_update(ref, b, 0.97, tweaked, update_actor=k % 2 == 1, generator=g_r)
        info_f = fast.update(b, 0.97, tweaked, update_actor=k % 2 == 1, generator=g_f)
        assert info_r.keys() == info_f.keys()
        for key in info_r:
            assert info_f[key] == pytest.approx(info_r[key], rel=1e-5, abs=1e-6), key


def _assert_agents_close(a: TD3Agent, b: TD3Agent, tol: float = 1e-5):
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        torch.testing.assert_close(y, x, rtol=tol, atol=tol, msg=name)
    for oa, ob in ((a.actor_opt, b.actor_opt), (a.critic_opt, b.critic_opt)):
        sa, sb = oa.state_dict()["state"], ob.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for i in sa:
            assert float(sa[i]["step"]) == float(sb[i]["step"])
            for key in ("exp_avg", "exp_avg_sq"):
                torch.testing.assert_close(sb[i][key], sa[i][key], rtol=1e-4, atol=1e-9)


def test_fp32_fast_td3_equals_reference_over_steps():
    torch.manual_seed(4)
    ref = TD3Agent(OBS, ACT)
    mine = copy.deepcopy(ref)
    fast = FastTD3(mine)
    _run_both(ref, fast, steps=8, seed=0)
    fast.sync_to_agent()
    _assert_agents_close(ref, mine)


def test_fast_td3_continues_an_agent_with_optimizer_state():
    """Reference steps first, then hand over to FastTD3 (Adam moments and step carried)."""
    torch.manual_seed(5)
    ref = TD3Agent(OBS, ACT)
    rng, g = np.random.default_rng(7), torch.Generator().manual_seed(7)
    for k in range(3):
        td3_update(ref, _batch(rng), 0.97, update_actor=k % 2 == 1, generator=g)
    mine = copy.deepcopy(ref)
    fast = FastTD3(mine)
    _run_both(ref, fast, steps=4, seed=1, n0=3)
    fast.sync_to_agent()
    _assert_agents_close(ref, mine)


def test_bf16_td3_close_to_fp32_and_validation():
    torch.manual_seed(6)
    agent = TD3Agent(OBS, ACT)
    b = _batch(np.random.default_rng(0), B=256)
    out = {}
    for prec in ("fp32", "bf16"):
        f = FastTD3(copy.deepcopy(agent), precision=prec)
        noise = torch.zeros(b.action.shape)
        grads, loss, _, _ = f._critic_grads(f.critic, f.critic_target, f.actor_target, b.obs,
                                            b.action, b.reward, b.next_obs, b.not_done, noise,
                                            0.99)
        out[prec] = (torch.cat([x.reshape(-1) for x in grads]), loss.item())
    cos = torch.nn.functional.cosine_similarity(out["bf16"][0], out["fp32"][0], dim=0).item()
    assert cos > 0.99, cos
    assert out["bf16"][1] == pytest.approx(out["fp32"][1], rel=2e-2)
    with pytest.raises(ValueError, match="precision='fp16'"):
        FastTD3(agent, precision="fp16")
    f = FastTD3(agent)
    with pytest.raises(ValueError, match="reward has shape"):
        f.update(b, 0.99, reward=torch.zeros(3))
    with pytest.raises(ValueError, match="gamma=1.5"):
        f.update(b, 1.5)


def test_compiled_fp32_fast_td3_equals_reference():
    """The torch.compile-d step (one graph per step kind, Adam inside) keeps the numbers."""
    torch.manual_seed(8)
    ref = TD3Agent(OBS, ACT, TD3Config(hidden=(32, 32)))
    mine = copy.deepcopy(ref)
    fast = FastTD3(mine, compile=True)
    _run_both(ref, fast, steps=6, seed=2)
    fast.sync_to_agent()
    _assert_agents_close(ref, mine)


# ---------------------------------------------------------------------- wired into training
TINY = dict(env=PUDDLE_ID, gamma=0.9, total_steps=500, start_steps=150, hidden=(16, 16),
            batch_size=32, eval_every=200, eval_episodes=2, final_episodes=2, tweak=True,
            tweak_every=4, tweak_segments=8, tweak_max_len=10, tweak_pairs=64,
            tweak_hidden=(16,), tweak_warmup=250, checkpoint_every=250, progress=False)


def test_trainer_fused_td3_tracks_the_reference(tmp_path):
    """Same run, td3_impl fused vs reference: same numbers within float rounding."""
    trainers = {impl: Trainer(TrainConfig(**{**TINY, "tweak": False}, td3_impl=impl, seed=1),
                              tmp_path / impl) for impl in ("fused", "reference")}
    for tr in trainers.values():
        for _ in range(230):  # 80 updates
            tr.env_step()
            tr.learn()
            tr.step += 1
    f, r = trainers["fused"], trainers["reference"]
    assert f.fast is not None and r.fast is None and f.n_updates == r.n_updates == 80
    assert f.last_td3.keys() == r.last_td3.keys()
    for k in r.last_td3:
        assert f.last_td3[k] == pytest.approx(r.last_td3[k], rel=1e-4, abs=1e-5), k
    fd, rd = f.state_dict(), r.state_dict()  # state_dict syncs the fused state back
    for k, v in rd["agent"].items():
        torch.testing.assert_close(fd["agent"][k], v, rtol=1e-4, atol=1e-5, msg=k)
    for opt in ("actor_opt", "critic_opt"):
        sf, sr = fd["agent_optim"][opt]["state"], rd["agent_optim"][opt]["state"]
        assert sf.keys() == sr.keys()
        assert {float(s["step"]) for s in sf.values()} == {float(s["step"]) for s in sr.values()}


def test_fused_resume_after_kill_gives_the_uninterrupted_numbers(tmp_path):
    """Checkpoints of the fused path are complete: kill after the step-250 checkpoint,
    resume, end with the uninterrupted run's numbers bit for bit."""
    base = dict(TINY, seed=2, td3_impl="fused")
    full = train(TrainConfig(**base, run_dir=str(tmp_path / "full")))
    cfg = TrainConfig(**base, run_dir=str(tmp_path / "killed"))
    train(cfg, stop_at=380)
    assert runs.load(tmp_path / "killed" / runs.CHECKPOINT)["step"] == 250
    resumed = train(dataclasses.replace(cfg, resume=True))
    assert (resumed / runs.EVALS).read_text() == (full / runs.EVALS).read_text()
    a, b = runs.load(full / runs.CHECKPOINT), runs.load(resumed / runs.CHECKPOINT)
    for k, v in a["agent"].items():
        assert torch.equal(b["agent"][k], v), k
    for opt, n_params in (("actor_opt", 6), ("critic_opt", 12)):
        sa, sb = a["agent_optim"][opt]["state"], b["agent_optim"][opt]["state"]
        assert len(sa) == n_params and sa.keys() == sb.keys()  # every parameter has state
        for i in sa:
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(sa[i][key], sb[i][key]), (opt, i, key)
    n_updates = TINY["total_steps"] - TINY["start_steps"]
    assert {float(s["step"]) for s in a["agent_optim"]["critic_opt"]["state"].values()} == {
        float(n_updates)}


def test_train_config_td3_options_validation():
    with pytest.raises(ValueError, match="td3_impl='fast'"):
        TrainConfig(td3_impl="fast")
    with pytest.raises(ValueError, match="td3_precision='fp16'"):
        TrainConfig(td3_precision="fp16")
    with pytest.raises(ValueError, match="td3_impl='reference' runs fp32 only"):
        TrainConfig(td3_impl="reference", td3_precision="bf16")
