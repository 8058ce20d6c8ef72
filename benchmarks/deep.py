"""Benchmark: the deep path on this CPU, side by side in one process, one torch thread.

Parts (``--parts``, default all):

* ``tweaker``: one reward-tweaker update at the paper's size (``--segments`` x 100 states,
  every segment full length, MLP |s|-256-256-256-1, 4096 pairs): the reference
  :func:`rt.deep.tweaker.tweaker_update` with glibc's default allocator, then (after
  :func:`rt.deep.cpu.tune_allocator`) the reference again, the fast fp32 path and the fast
  bf16 path; achieved GFLOP/s next to a plain (M x 256) x (256 x 256) matmul of the same
  dtype measured in the same run.
* ``td3``: environment steps/s on Hopper-v5 over ``--steps`` steps after learning starts
  (``--learning-starts`` random steps first, not timed), one TD3 update per step, batch
  256, 256-256 networks, the TD3 paper's hyper-parameters: Stable-Baselines3's TD3, our
  plain finite-horizon TD3 (``rt.deep.train.Trainer``, reference update), and the same
  loop with :class:`rt.deep.fast_td3.FastTD3` (eager fp32; with ``--compile`` also
  compiled fp32 and compiled bf16 -- bf16 TD3 is experimental, not a default).
* ``tweak``: steps/s of TD3 + reward tweaking (one tweaker update every 4 steps, the
  paper's 4096 pairs, segments of up to 100 states at the buffer's natural lengths) with
  256, 64 and 32 segments per update: reference (TD3 + tweaker) versus fast (FastTD3 fp32 +
  bf16 tweaker on AMX CPUs).
* ``profile`` (not in the default set): torch.profiler tables of the four updates
  (source of ``docs/profile.md``).

Timings are best-of / medians within this run; the machine may be shared, so compare the
ratios printed by one run, not absolute numbers across runs.

Usage::

    python benchmarks/deep.py                       # everything, defaults
    python benchmarks/deep.py --parts tweaker       # the tweaker micro-benchmark only
    python benchmarks/deep.py --steps 3000 --compile
    python benchmarks/deep.py --parts profile       # where the time goes (tuned malloc)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from rt.deep.buffer import Segments  # noqa: E402
from rt.deep.cpu import has_amx_bf16, resolve_precision, tune_allocator  # noqa: E402
from rt.deep.fast_td3 import FastTD3  # noqa: E402
from rt.deep.fast_tweaker import fast_tweaker_update  # noqa: E402
from rt.deep.train import TrainConfig, Trainer  # noqa: E402
from rt.deep.tweaker import RewardTweaker, tweaker_update  # noqa: E402

HIDDEN = 256


def tweaker_flops(m: int, obs_dim: int, hidden: tuple[int, ...] = (256, 256, 256)) -> float:
    """FLOPs of forward + backward of the MLP on ``m`` rows (no input gradient)."""
    widths = (obs_dim, *hidden, 1)
    fwd = sum(2 * m * a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    dgrad = sum(2 * m * a * b for a, b in zip(widths[1:-1], widths[2:], strict=True))
    return 2 * fwd + dgrad  # forward, weight gradients (= forward), input gradients


def _timeit(fn, repeat: int, warmup: int = 2) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), float(np.median(ts))


def bench_tweaker(n_seg: int, length: int, obs_dim: int, repeat: int) -> None:
    print(f"\n== tweaker update: {n_seg} segments x {length} states, obs_dim {obs_dim}, "
          f"4096 pairs, MLP {obs_dim}-256-256-256-1 ==")
    torch.manual_seed(0)
    m = n_seg * length
    segs = Segments(obs=torch.randn(n_seg, length, obs_dim), reward=torch.randn(n_seg, length),
                    length=torch.full((n_seg,), length), mask=torch.ones(n_seg, length,
                                                                        dtype=torch.bool))
    flops = tweaker_flops(m, obs_dim)
    tw = RewardTweaker(obs_dim)
    opt = torch.optim.Adam(tw.parameters(), lr=3e-4)
    gen = torch.Generator().manual_seed(0)
    a32, w32 = torch.randn(m, HIDDEN), torch.randn(HIDDEN, HIDDEN)
    a16, w16 = a32.bfloat16(), w32.bfloat16()
    mm_flops = 2 * m * HIDDEN * HIDDEN
    rows = []

    def ref():
        tweaker_update(tw, opt, segs, 0.99, 4096, gen)

    def fast(prec):
        return lambda: fast_tweaker_update(tw, opt, segs, 0.99, 4096, gen, precision=prec)

    rows.append(("reference, default malloc", _timeit(ref, repeat)))
    tuned = tune_allocator()
    # the rest interleaved round by round, so that load from other processes hits all alike
    variants = {f"reference, tuned malloc ({tuned})": ref, "fast fp32": fast("fp32"),
                "fast bf16": fast("bf16")}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for fn in variants.values():
        fn(), fn()  # warm-up (oneDNN kernels, allocator)
    for _ in range(repeat):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    rows += [(k, (min(v), float(np.median(v)))) for k, v in times.items()]
    mm32 = _timeit(lambda: a32 @ w32, repeat * 3)
    mm16 = _timeit(lambda: a16 @ w16, repeat * 3)
    base = rows[0][1][1]
    print(f"{'variant':<32}{'best ms':>10}{'median ms':>11}{'GFLOP/s':>10}{'speed-up':>10}")
    for name, (best, med) in rows:
        print(f"{name:<32}{best * 1e3:>10.1f}{med * 1e3:>11.1f}{flops / med / 1e9:>10.0f}"
              f"{base / med:>10.2f}")
    print(f"update: {flops / 1e9:.1f} GFLOP (forward + backward)")
    for name, (_best, med) in (("matmul fp32", mm32), ("matmul bf16", mm16)):
        print(f"plain {name} ({m}x256)x(256x256): {med * 1e3:.2f} ms, "
              f"{mm_flops / med / 1e9:.0f} GFLOP/s")


def _sb3_steps_per_s(steps: int, learning_starts: int, seed: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.t0 = None

        def _on_step(self) -> bool:
            if self.num_timesteps == learning_starts:
                self.t0 = time.perf_counter()
            return True

    env = gym.make("Hopper-v5")
    k = env.action_space.shape[0]
    model = TD3("MlpPolicy", env, learning_rate=3e-4, buffer_size=learning_starts + steps,
                learning_starts=learning_starts, batch_size=256, tau=0.005, gamma=0.99,
                train_freq=1, gradient_steps=1, policy_delay=2, target_policy_noise=0.2,
                target_noise_clip=0.5, action_noise=NormalActionNoise(np.zeros(k),
                                                                      0.1 * np.ones(k)),
                policy_kwargs={"net_arch": [256, 256]}, device="cpu", seed=seed, verbose=0)
    clock = Clock()
    model.learn(total_timesteps=learning_starts + steps, callback=clock)
    return steps / (time.perf_counter() - clock.t0)


def _make_trainer(steps: int, learning_starts: int, seed: int, tweak: bool,
                  n_seg: int = 256) -> Trainer:
    cfg = TrainConfig(env="Hopper-v5", mode="finite", total_steps=learning_starts + steps,
                      start_steps=learning_starts, seed=seed, eval_every=10**9,
                      checkpoint_every=10**9, progress=False, tweak=tweak,
                      tweak_segments=n_seg, tweak_warmup=learning_starts)
    return Trainer(cfg, run_dir=None)  # type: ignore[arg-type]  # run_dir unused here


def fast_learn(trainer: Trainer, fast: FastTD3, precision: str) -> None:
    """``Trainer.learn`` with :class:`FastTD3` and :func:`fast_tweaker_update` (the hook)."""
    cfg = trainer.cfg
    if trainer.step < cfg.start_steps:
        return
    batch = trainer.buffer.sample(cfg.batch_size, trainer.rng)
    reward = None
    if trainer.tweaker is not None and trainer.step >= cfg.tweak_warmup:
        with torch.no_grad():
            reward = trainer.tweaker(batch.obs)
    trainer.n_updates += 1
    trainer.last_td3 = fast.update(batch, cfg.gamma, reward,
                                   update_actor=trainer.n_updates % cfg.policy_delay == 0,
                                   generator=trainer.gen)
    if trainer.tweaker is not None and trainer.step % cfg.tweak_every == 0:
        segs = trainer.buffer.sample_segments(cfg.tweak_segments, cfg.tweak_max_len, trainer.rng)
        fast_tweaker_update(trainer.tweaker, trainer.tweak_opt, segs, cfg.gamma, cfg.tweak_pairs,
                            trainer.gen, precision=precision)


def _trainer_steps_per_s(trainer: Trainer, learn) -> tuple[float, float]:
    """(steps/s after learning starts, mean tweaker segment length seen or nan)."""
    cfg = trainer.cfg
    while trainer.step < cfg.start_steps:
        trainer.env_step()
        learn()
        trainer.step += 1
    t0 = time.perf_counter()
    while trainer.step < cfg.total_steps:
        trainer.env_step()
        learn()
        trainer.step += 1
    sps = (cfg.total_steps - cfg.start_steps) / (time.perf_counter() - t0)
    mean_len = float("nan")
    if trainer.tweaker is not None:
        segs = trainer.buffer.sample_segments(cfg.tweak_segments, cfg.tweak_max_len,
                                              np.random.default_rng(0))
        mean_len = float(segs.length.float().mean())
    return sps, mean_len


def bench_td3(steps: int, learning_starts: int, seed: int, compile_: bool) -> None:
    print(f"\n== TD3 on Hopper-v5: steps/s over {steps} steps after {learning_starts} random "
          "steps, batch 256, 256-256 ==")
    res = {"Stable-Baselines3 TD3": _sb3_steps_per_s(steps, learning_starts, seed)}
    tr = _make_trainer(steps, learning_starts, seed, tweak=False)
    res["rt TD3, reference update"] = _trainer_steps_per_s(tr, tr.learn)[0]
    variants = [("rt TD3, FastTD3 fp32 eager", "fp32", False)]
    if compile_:
        variants += [("rt TD3, FastTD3 fp32 compiled", "fp32", True),
                     ("rt TD3, FastTD3 bf16 compiled (exp.)", "bf16", True)]
    for name, prec, comp in variants:
        tr = _make_trainer(steps, learning_starts, seed, tweak=False)
        fast = FastTD3(tr.agent, precision=prec, compile=comp)
        if comp:  # compile outside the timed window, on a copy (state unchanged)
            warm = FastTD3(copy.deepcopy(tr.agent), precision=prec, compile=False)
            warm._critic_grads, warm._actor_grads = fast._critic_grads, fast._actor_grads
            b = _warm_batch(tr)
            t0 = time.perf_counter()
            warm.update(b, 0.99, update_actor=True, generator=torch.Generator())
            warm.update(b, 0.99, update_actor=False, generator=torch.Generator())
            print(f"  {name}: first-call compile {time.perf_counter() - t0:.1f} s")
        res[name] = _trainer_steps_per_s(tr, lambda tr=tr, fast=fast, prec=prec:
                                         fast_learn(tr, fast, prec))[0]
    sb3 = res["Stable-Baselines3 TD3"]
    ref = res["rt TD3, reference update"]
    print(f"{'variant':<40}{'steps/s':>9}{'/ SB3':>8}{'/ ref':>8}")
    for name, sps in res.items():
        print(f"{name:<40}{sps:>9.1f}{sps / sb3:>8.2f}{sps / ref:>8.2f}")


def _warm_batch(tr: Trainer):
    from rt.deep.buffer import Batch

    B = tr.cfg.batch_size
    return Batch(torch.randn(B, tr.obs_dim), torch.zeros(B, tr.act_dim), torch.zeros(B),
                 torch.randn(B, tr.obs_dim), torch.ones(B))


def bench_tweak(steps: int, learning_starts: int, seed: int, seg_counts: list[int]) -> None:
    prec = resolve_precision("auto")
    print(f"\n== TD3 + reward tweaking on Hopper-v5: steps/s over {steps} steps after "
          f"{learning_starts} random steps; tweaker every 4 steps, natural segment lengths; "
          f"fast = FastTD3 fp32 + tweaker {prec} ==")
    print(f"{'segments':>9}{'mean len':>10}{'ref steps/s':>13}{'fast steps/s':>14}{'ratio':>8}")
    for n in seg_counts:
        tr = _make_trainer(steps, learning_starts, seed, tweak=True, n_seg=n)
        ref, mean_len = _trainer_steps_per_s(tr, tr.learn)
        tr = _make_trainer(steps, learning_starts, seed, tweak=True, n_seg=n)
        fast = FastTD3(tr.agent)
        fst, _ = _trainer_steps_per_s(tr, lambda tr=tr, fast=fast: fast_learn(tr, fast, prec))
        print(f"{n:>9}{mean_len:>10.1f}{ref:>13.1f}{fst:>14.1f}{fst / ref:>8.2f}")


def profile_updates(n_seg: int) -> None:
    """torch.profiler tables (self CPU time) of the four updates, 3 tweaker / 50 TD3 calls."""
    from torch.profiler import profile

    from rt.deep.buffer import Batch
    from rt.deep.td3 import TD3Agent, td3_update

    torch.manual_seed(0)
    d, L = 12, 100
    segs = Segments(obs=torch.randn(n_seg, L, d), reward=torch.randn(n_seg, L),
                    length=torch.full((n_seg,), L), mask=torch.ones(n_seg, L, dtype=torch.bool))
    tw = RewardTweaker(d)
    opt = torch.optim.Adam(tw.parameters(), lr=3e-4)
    gen = torch.Generator().manual_seed(0)
    B = 256
    batch = Batch(torch.randn(B, d), torch.rand(B, 3) * 2 - 1, torch.randn(B), torch.randn(B, d),
                  torch.ones(B))
    agent = TD3Agent(d, 3)
    fast = FastTD3(copy.deepcopy(agent))
    cases = [
        ("reference tweaker_update", 3,
         lambda i: tweaker_update(tw, opt, segs, 0.99, 4096, gen)),
        ("fast_tweaker_update bf16", 3,
         lambda i: fast_tweaker_update(tw, opt, segs, 0.99, 4096, gen, precision="bf16")),
        ("reference td3_update", 50,
         lambda i: td3_update(agent, batch, 0.99, update_actor=i % 2 == 0, generator=gen)),
        ("FastTD3.update fp32 eager", 50,
         lambda i: fast.update(batch, 0.99, update_actor=i % 2 == 0, generator=gen)),
    ]
    for name, n, fn in cases:
        for i in range(4):
            fn(i)
        with profile() as prof:
            for i in range(n):
                fn(i)
        print(f"\n== profile: {name}, {n} calls ==")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", nargs="+", default=["tweaker", "td3", "tweak"],
                   choices=["tweaker", "td3", "tweak", "profile"])
    p.add_argument("--steps", type=int, default=3000, help="timed env steps per TD3 variant")
    p.add_argument("--tweak-steps", type=int, default=400,
                   help="timed env steps per TD3 + tweaker variant")
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--segments", type=int, default=256, help="tweaker micro-benchmark size")
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--compile", action="store_true", help="also time compiled FastTD3")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    for name in ("steps", "tweak_steps", "learning_starts", "segments", "repeat"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)}, expected >= 1")
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, python {platform.python_version()}, "
          f"{platform.processor() or platform.machine()}, threads {torch.get_num_threads()}, "
          f"AMX bf16: {has_amx_bf16()}, load average {os.getloadavg()}")
    if "tweaker" in args.parts:
        bench_tweaker(args.segments, 100, 12, args.repeat)
    tune_allocator()  # all end-to-end variants run with the tuned allocator
    if "td3" in args.parts:
        bench_td3(args.steps, args.learning_starts, args.seed, args.compile)
    if "tweak" in args.parts:
        bench_tweak(args.tweak_steps, args.learning_starts, args.seed, [256, 64, 32])
    if "profile" in args.parts:
        profile_updates(args.segments)
    print(f"\nload average at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
