"""``--device`` for TD3 (issue 13): device resolution, batches to a device, and that the CPU
numbers are those of the agent without a device, bit for bit (``torch.equal``).

No CUDA here: the CUDA branches are checked only for their errors (``torch.cuda`` patched);
``meta`` tensors stand for "a tensor on another device".
"""

import numpy as np
import pytest
import torch

from rt.deep.buffer import Batch, EpisodeReplayBuffer, Segments
from rt.deep.config import TD3Config
from rt.deep.device import DEVICES, resolve_device, to_device
from rt.deep.td3 import TD3Agent

torch.set_num_threads(1)

CPU = torch.device("cpu")


def random_buffer(seed: int = 0, obs_dim: int = 3, act_dim: int = 2) -> EpisodeReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = EpisodeReplayBuffer(obs_dim, act_dim, 200, time_feature=True, time_limit=10)
    for t in range(200):
        end = t % 10 == 9
        buf.add(rng.standard_normal(obs_dim), rng.uniform(-1, 1, act_dim),
                float(rng.standard_normal()), rng.standard_normal(obs_dim), terminated=end,
                episode_end=end)
    return buf


def flat_state(agent: TD3Agent) -> dict[str, torch.Tensor]:
    st = agent.get_state()
    out = {f"{n}.{k}": v for n in ("actor", "critic", "actor_target", "critic_target")
           for k, v in st[n].items()}
    for opt in ("actor_opt", "critic_opt"):
        out[f"{opt}.step"] = torch.tensor(st[opt]["step"])
        for m in ("exp_avg", "exp_avg_sq"):
            out.update({f"{opt}.{m}.{k}": v for k, v in st[opt][m].items()})
    return out


def assert_same_state(a: TD3Agent, b: TD3Agent) -> None:
    sa, sb = flat_state(a), flat_state(b)
    assert sa.keys() == sb.keys()
    differ = [k for k in sa if not torch.equal(sa[k], sb[k])]
    assert differ == []


def train_steps(agent: TD3Agent, n: int, seed: int = 0, tweak: bool = False) -> list[dict]:
    """``n`` updates on batches of one buffer; ``tweak``: a reward override (the r~ path)."""
    buf = random_buffer()
    rng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    infos = []
    for i in range(n):
        batch = to_device(buf.sample(32, rng), agent.device)
        reward = 0.5 * batch.reward + 0.1 if tweak else None
        infos.append(agent.update(batch, 0.9, reward, update_actor=i % 2 == 1, generator=gen))
    return infos


def make(device=None, seed: int = 0, precision: str = "fp32", **kw) -> TD3Agent:
    torch.manual_seed(seed)
    cfg = TD3Config(hidden=(16, 16), lr=1e-3, precision=precision)
    return TD3Agent(3, 2, cfg, **kw) if device is None else TD3Agent(3, 2, cfg, device=device)


def test_resolve_device(monkeypatch):
    assert DEVICES == ("auto", "cpu", "cuda")
    assert resolve_device("cpu") == CPU
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == CPU
    with pytest.raises(ValueError, match=r"device='cuda', but torch.cuda.is_available\(\) is "
                                         "False"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match=r"device='cuda:1', but torch.cuda.is_available"):
        resolve_device("cuda:1")
    with pytest.raises(ValueError, match="device='cuda'"):
        TD3Agent(3, 2, TD3Config(hidden=(4,)), device="cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")  # no CUDA call is made
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(ValueError, match=r"device='cuda:1', but torch.cuda.device_count\(\) is 1"):
        resolve_device("cuda:1")
    for bad in ("gpu", "CPU", "cuda:x", "", None, 0):
        with pytest.raises(ValueError, match=f"device={bad!r}"):
            resolve_device(bad)
    with pytest.raises(ValueError, match="device=3"):
        TD3Agent(3, 2, TD3Config(hidden=(4,)), device=3)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_explicit_cpu_equals_the_default_bit_for_bit(precision):
    """``device=None``, ``"cpu"``, ``torch.device("cpu")`` (and ``"auto"`` without CUDA):
    the same initial weights and the same numbers after updates with and without r~."""
    names = [None, "cpu", CPU] + ([] if torch.cuda.is_available() else ["auto"])
    agents = [make(d, precision=precision) for d in names]
    assert all(a.device == CPU for a in agents)
    infos = [train_steps(a, 6, tweak=precision == "fp32") for a in agents]
    for a, info in zip(agents[1:], infos[1:], strict=True):
        assert_same_state(agents[0], a)
        assert info == infos[0]
    obs = np.random.default_rng(3).standard_normal(3)
    acts = [a.act(obs, np.full(2, 0.1)) for a in agents]
    assert all(isinstance(x, np.ndarray) and x.dtype == np.float32 for x in acts)
    assert all(np.array_equal(acts[0], x) for x in acts[1:])
    # the updates did something (the comparison is not between untouched agents)
    assert not torch.equal(flat_state(agents[0])["critic.weights.0"],
                           flat_state(make())["critic.weights.0"])


def test_get_state_is_cpu_copies():
    agent = make("cpu")
    train_steps(agent, 2)
    st = flat_state(agent)
    assert all(v.device == CPU for v in st.values())
    before = {k: v.clone() for k, v in st.items()}
    for v in st.values():  # copies: changing them leaves the agent alone
        if v.is_floating_point():
            v.add_(1.0)
    assert all(torch.equal(before[k], v) for k, v in flat_state(agent).items())


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_checkpoint_loads_into_a_fresh_agent_with_identical_updates(tmp_path, precision):
    a = make("cpu", seed=0, precision=precision)
    train_steps(a, 5, seed=1)
    torch.save(a.get_state(), tmp_path / "agent.pt")
    b = make("cpu", seed=7, precision=precision)  # other initial weights
    with pytest.raises(AssertionError):
        assert_same_state(a, b)
    b.set_state(torch.load(tmp_path / "agent.pt", weights_only=True))
    assert_same_state(a, b)
    ia, ib = train_steps(a, 6, seed=2, tweak=True), train_steps(b, 6, seed=2, tweak=True)
    assert ia == ib
    assert_same_state(a, b)
    assert a.get_state()["critic_opt"]["step"] == 11


def test_update_refuses_a_batch_on_another_device():
    agent = make("cpu")
    batch = random_buffer().sample(8, np.random.default_rng(0))
    meta = to_device(batch, "meta")  # stands for "a tensor on another device"
    with pytest.raises(ValueError, match=r"batch.obs.device=meta.*agent's device=cpu"):
        agent.update(meta, 0.9)
    with pytest.raises(ValueError, match=r"reward.device=meta"):
        agent.update(batch, 0.9, reward=torch.zeros(8, device="meta"))
    assert agent.get_state()["critic_opt"]["step"] == 0  # nothing changed


def test_to_device_moves_every_field_and_keeps_cpu_tensors():
    buf = random_buffer()
    rng = np.random.default_rng(0)
    batch = buf.sample(8, rng)
    same = to_device(batch, "cpu")
    assert isinstance(same, Batch) and same is not batch
    assert all(getattr(same, f) is getattr(batch, f)  # no copy on the CPU
               for f in ("obs", "action", "reward", "next_obs", "not_done"))
    meta = to_device(batch, torch.device("meta"))
    assert all(getattr(meta, f).device.type == "meta"
               for f in ("obs", "action", "reward", "next_obs", "not_done"))
    assert batch.obs.device == CPU  # the input is not changed
    segs = to_device(buf.sample_segments(4, 5, rng), "meta")
    assert isinstance(segs, Segments)
    assert {segs.obs.device.type, segs.mask.device.type, segs.length.device.type} == {"meta"}
    assert segs.length.dtype == torch.int64
    with pytest.raises(ValueError, match="batch=dict"):
        to_device({"obs": batch.obs}, "cpu")


def test_resolve_precision_per_device(monkeypatch):
    from rt.deep.cpu import resolve_precision

    cpu_auto = resolve_precision("auto")
    assert resolve_precision("auto", None) == resolve_precision("auto", CPU) == cpu_auto
    for bf16 in (True, False):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda bf16=bf16: bf16)
        want = "bf16" if bf16 else "fp32"
        assert resolve_precision("auto", "cuda") == want
        assert resolve_precision("auto", torch.device("cuda:0")) == want
        assert resolve_precision("auto", "cpu") == cpu_auto  # the CPU rule, not CUDA's
    assert resolve_precision("fp32", "cuda") == "fp32"
    with pytest.raises(ValueError, match="precision='fp16'"):
        resolve_precision("fp16", "cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (never run here)")
def test_cuda_agent_matches_cpu_up_to_rounding_and_checkpoints_are_portable():
    """On a CUDA machine: the same initial weights, fp32 updates equal to the CPU's up to
    float rounding, CPU state, a CUDA checkpoint loading into a CPU agent and back."""
    cpu, gpu = make("cpu"), make("cuda")
    assert gpu.device.type == "cuda" and gpu.device.index is not None
    assert_same_state(cpu, gpu)  # initialised on the CPU, then moved
    train_steps(cpu, 6, tweak=True), train_steps(gpu, 6, tweak=True)
    sc, sg = flat_state(cpu), flat_state(gpu)
    assert all(v.device == CPU for v in sg.values())
    for k in sc:
        torch.testing.assert_close(sg[k], sc[k], rtol=1e-4, atol=1e-5)
    obs = np.zeros(3)
    np.testing.assert_allclose(gpu.act(obs), cpu.act(obs), rtol=1e-4, atol=1e-5)
    back = make("cpu", seed=5)
    back.set_state(gpu.get_state())
    assert_same_state(back, gpu)
