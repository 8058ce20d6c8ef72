"""Benchmark: the deep path on this CPU, side by side in one process, one torch thread.

Parts (``--parts``, default all but ``profile``):

* ``tweaker``: one reward-tweaker update at the paper's size (``--segments`` x 100 states,
  every segment full length, MLP |s|-256-256-256-1, 4096 pairs): the reference
  :func:`rt.deep.tweaker.tweaker_update` with glibc's default allocator, then (after
  :func:`rt.deep.cpu.tune_allocator`) the reference again, the fast fp32 path, the fast
  bf16 path and the compiled bf16 path; achieved GFLOP/s next to a plain
  (M x 256) x (256 x 256) matmul of the same dtype measured in the same run.
* ``td3``: environment steps/s on Hopper-v5 over ``--steps`` steps after learning starts
  (``--learning-starts`` random steps and 3 learning steps first, not timed; their time,
  which holds the compile, is printed), one TD3 update per step, batch 256, 256-256
  networks, the TD3 paper's hyper-parameters: Stable-Baselines3's TD3, then
  ``rt.deep.train.Trainer`` (the loop of ``rt deep train``; :class:`rt.deep.td3.TD3Agent`)
  with ``--td3-precision`` fp32 / bf16 and ``--td3-compile`` off / on (bf16 TD3 is
  experimental).  Needs Stable-Baselines3: ``pip install -e ".[bench]"``.
* ``tweak``: steps/s of TD3 + reward tweaking (one tweaker update every 4 steps, the
  paper's 4096 pairs, segments of up to 100 states) with 256, 64 and 32 segments per
  update, at the natural segment lengths of the Hopper episodes and with every segment
  (almost) 100 states long ('full': ``--prefill`` synthetic transitions in 10,000-step
  episodes are stored first); the mean segment length seen by the timed updates is
  printed.  Variants: fp32 TD3 + fp32 tweaker, fp32 TD3 + bf16 tweaker (``auto``),
  compiled fp32 TD3 + compiled bf16 tweaker, compiled bf16 TD3 + compiled bf16 tweaker.
* ``compile``: first-call seconds of the compiled paths in fresh processes, cold (empty
  inductor cache) and warm (same cache directory again).
* ``budget``: steps/s of TD3 alone, RT at the paper's tweaker budget (an update every 4
  steps over 256 segments of up to 100 states) and RT at cheaper budgets (``--budgets``:
  ``every/subsample`` points, e.g. ``12/10`` = an update every 12 steps over 10 states
  drawn from each segment, ``4/0/64x64`` = the paper's data through a 64-64 MLP, or a
  budget preset's name, ``tweak-1/10``), fp32 throughout, on Hopper-v5 with 'full' segments (as late
  in a 1M-step run, where episodes are long), interleaved; the tweaker's FLOPs per
  environment step of each and the plain fp32 matmul GFLOP/s of this CPU beside them.
* ``seeds``: K seeds in one process (:mod:`rt.deep.multiseed`, stacked TD3) against K
  single runs on the same core (whose summed throughput is one run's steps/s): the
  testbed's 64-64 networks (batch 128) and Hopper's 256-256 (batch 256), TD3 without
  the tweaker, ``--ks`` values of K; env steps/s summed over the seeds, and the ratio.

Timings are best-of / medians within this run; the machine may be shared, so compare the
ratios printed by one run, not absolute numbers across runs.

Usage::

    python benchmarks/deep.py                       # everything, defaults
    python benchmarks/deep.py --parts tweaker       # the tweaker micro-benchmark only
    python benchmarks/deep.py --steps 3000 --tweak-steps 600 --no-compile
    python benchmarks/deep.py --parts profile       # where the time goes (tuned malloc)
    python benchmarks/deep.py --parts budget seeds  # tweaker budgets; K seeds per process
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from sb3_td3_hopper import MISSING  # noqa: E402  (benchmarks/, this script's folder)

from rt.deep import run_files  # noqa: E402
from rt.deep.buffer import Segments  # noqa: E402
from rt.deep.config import TD3Config, TrainConfig  # noqa: E402
from rt.deep.cpu import has_amx_bf16, resolve_precision, tune_allocator  # noqa: E402
from rt.deep.td3 import TD3Agent  # noqa: E402
from rt.deep.train import Trainer  # noqa: E402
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

    def fast(prec, comp=False):
        return lambda: tweaker_update(tw, opt, segs, 0.99, 4096, gen, precision=prec,
                                           compile=comp)

    rows.append(("reference, default malloc", _timeit(ref, repeat)))
    tuned = tune_allocator()
    # the rest interleaved round by round, so that load from other processes hits all alike
    variants = {f"reference, tuned malloc ({tuned})": ref, "fast fp32": fast("fp32"),
                "fast bf16": fast("bf16"), "fast bf16 compiled": fast("bf16", True)}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for name, fn in variants.items():
        t0 = time.perf_counter()
        fn(), fn()  # warm-up (oneDNN kernels, allocator, compile)
        print(f"  {name}: first two calls {time.perf_counter() - t0:.2f} s")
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


class _SB3Runner:
    """Stable-Baselines3 TD3 with our hyper-parameters, advanced in timed chunks."""

    def __init__(self, steps: int, learning_starts: int, seed: int) -> None:
        import gymnasium as gym
        from sb3_td3_hopper import make_td3  # benchmarks/ (this script's folder)

        self.learning_starts = learning_starts
        self.model = make_td3(gym.make("Hopper-v5"), buffer_size=learning_starts + steps + WARM
                              + 10, learning_starts=learning_starts, seed=seed)

    def prepare(self) -> float:
        self.model.learn(total_timesteps=self.learning_starts)
        t0 = time.perf_counter()
        self.model.learn(total_timesteps=WARM, reset_num_timesteps=False)
        return time.perf_counter() - t0

    def run(self, k: int) -> float:
        t0 = time.perf_counter()
        self.model.learn(total_timesteps=k, reset_num_timesteps=False)
        return time.perf_counter() - t0


class _TrainerRunner:
    """A :class:`Trainer` advanced in timed chunks (env step + learn, as ``rt deep train``)."""

    def __init__(self, trainer: Trainer) -> None:
        self.tr = trainer
        self.lengths: list[float] = []

    def _steps(self, k: int) -> float:
        tr = self.tr
        t0 = time.perf_counter()
        for _ in range(k):
            tr.env_step()
            tr.learn()
            tr.step += 1
        return time.perf_counter() - t0

    def prepare(self) -> float:
        self._steps(self.tr.cfg.start_steps - self.tr.step)
        first = self._steps(WARM)
        if self.tr.tweaker is not None:  # record the segment lengths the updates really saw
            sample = self.tr.buffer.sample_segments

            def spy(*a, **k):
                segs = sample(*a, **k)
                self.lengths.append(float(segs.length.float().mean()))
                return segs

            self.tr.buffer.sample_segments = spy  # type: ignore[method-assign]
        return first

    def run(self, k: int) -> float:
        return self._steps(k)


def _interleaved(runners: dict[str, object], steps: int, rounds: int
                 ) -> dict[str, tuple[float, float]]:
    """{name: (steps/s, first-steps seconds)}: all runners prepared, then ``rounds`` rounds
    of ``steps / rounds`` timed steps each, runner after runner, so that load from other
    processes hits every variant alike."""
    first = {name: r.prepare() for name, r in runners.items()}
    spent = dict.fromkeys(runners, 0.0)
    chunk = max(1, steps // rounds)
    for _ in range(rounds):
        for name, r in runners.items():
            spent[name] += r.run(chunk)
    return {name: (chunk * rounds / spent[name], first[name]) for name in runners}


def _make_trainer(steps: int, learning_starts: int, seed: int, tweak: bool, n_seg: int = 256,
                  prefill: int = 0, **options) -> Trainer:
    """A Hopper-v5 :class:`Trainer` (finite mode) with room for ``prefill`` extra transitions;
    ``options``: ``rt deep train``'s flat names (``td3_precision``, ``td3_compile``,
    ``tweak_precision``, ``tweak_compile``)."""
    cfg = TrainConfig.flat(env="Hopper-v5", mode="finite",
                           total_steps=prefill + learning_starts + steps + WARM + 10,
                           start_steps=learning_starts, seed=seed, eval_every=10**9,
                           checkpoint_every=10**9, progress=False, tweak=tweak,
                           tweak_segments=n_seg, tweak_warmup=learning_starts, **options)
    tr = Trainer(cfg, run_dir=None)  # type: ignore[arg-type]  # run_dir unused here
    if prefill:
        _prefill_long_episodes(tr, prefill)
    return tr


WARM = 3  # untimed learning steps after learning starts (first calls: oneDNN, compile)
EP_LEN = 10_000  # synthetic episode length of --full-segments prefills


def _prefill_long_episodes(tr: Trainer, n: int) -> None:
    """Store ``n`` synthetic transitions in episodes of ``EP_LEN`` steps, so that almost
    every tweaker segment (start drawn uniformly) has the full ``tweak_max_len`` states."""
    rng = np.random.default_rng(123)
    obs = rng.standard_normal((n + 1, tr.obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, tr.act_dim)).astype(np.float32)
    rew = rng.standard_normal(n)
    for i in range(n):
        end = (i + 1) % EP_LEN == 0 or i == n - 1
        tr.buffer.add(obs[i], act[i], float(rew[i]), obs[i + 1], terminated=end,
                      episode_end=end)


TD3_VARIANTS = [  # (name, TrainConfig flat options)
    ("rt TD3, fp32 eager", dict()),
    ("rt TD3, bf16 eager (exp.)", dict(td3_precision="bf16")),
    ("rt TD3, fp32 compiled", dict(td3_compile=True)),
    ("rt TD3, bf16 compiled (exp.)", dict(td3_precision="bf16", td3_compile=True)),
]
BASE = TD3_VARIANTS[0][0]


_COMPILE_SNIPPET = """
import time, torch
torch.set_num_threads(1)
from rt.deep.buffer import Batch, Segments
from rt.deep.tweaker import tweaker_update
from rt.deep.config import TD3Config
from rt.deep.td3 import TD3Agent
from rt.deep.tweaker import RewardTweaker
what = {what!r}
t0 = time.perf_counter()
if what == "tweaker":
    tw = RewardTweaker(12)
    opt = torch.optim.Adam(tw.parameters())
    segs = Segments(torch.randn(256, 100, 12), torch.randn(256, 100),
                    torch.full((256,), 100), torch.ones(256, 100, dtype=torch.bool))
    g = torch.Generator().manual_seed(0)
    tweaker_update(tw, opt, segs, 0.99, 4096, g, precision="bf16", compile=True)
else:
    f = TD3Agent(12, 3, TD3Config(precision=what, compile=True))
    b = Batch(torch.randn(256, 12), torch.zeros(256, 3), torch.zeros(256),
              torch.randn(256, 12), torch.ones(256))
    f.update(b, 0.99, update_actor=True)
    f.update(b, 0.99, update_actor=False)
print(time.perf_counter() - t0)
"""


def bench_compile() -> None:
    """First-call seconds of each compiled path in fresh processes: cold (empty
    TORCHINDUCTOR_CACHE_DIR) then warm (the same, now filled, cache directory)."""
    import subprocess
    import sys
    import tempfile

    print("\n== compile time: first calls in a fresh process (cold: empty inductor cache; "
          "warm: second process, same cache dir) ==")
    print(f"{'compiled path':<44}{'cold s':>8}{'warm s':>8}")
    for what, name in (("fp32", "TD3Agent fp32 (critic step + actor step)"),
                       ("bf16", "TD3Agent bf16 (critic step + actor step)"),
                       ("tweaker", "tweaker bf16 MLP, 256 x 100 rows")):
        env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=tempfile.mkdtemp(prefix="rt-ind-"))
        times = []
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET.format(what=what)],
                                 env=env, capture_output=True, text=True, check=True)
            times.append(float(out.stdout.strip().splitlines()[-1]))
        print(f"{name:<44}{times[0]:>8.1f}{times[1]:>8.1f}", flush=True)


def bench_td3(steps: int, learning_starts: int, seed: int, compile_: bool,
              rounds: int) -> None:
    print(f"\n== TD3 on Hopper-v5: steps/s over {steps} steps ({rounds} interleaved rounds) "
          f"after {learning_starts} random + {WARM} untimed learning steps, batch 256, "
          "256-256; rt = rt deep train's Trainer ==")
    runners: dict[str, object] = {"Stable-Baselines3 TD3": _SB3Runner(steps, learning_starts,
                                                                      seed)}
    for name, fields in TD3_VARIANTS:
        if fields.get("td3_compile") and not compile_:
            continue
        runners[name] = _TrainerRunner(_make_trainer(steps, learning_starts, seed,
                                                     tweak=False, **fields))
    res = _interleaved(runners, steps, rounds)
    sb3 = res["Stable-Baselines3 TD3"][0]
    ref = res[BASE][0]
    print(f"{'variant':<40}{'steps/s':>9}{'/ SB3':>8}{'/ fp32':>8}{'first 3 steps s':>17}")
    for name, (sps, first) in res.items():
        print(f"{name:<40}{sps:>9.1f}{sps / sb3:>8.2f}{sps / ref:>8.2f}{first:>17.2f}",
              flush=True)


def _warm_batch(tr: Trainer):
    from rt.deep.buffer import Batch

    B = tr.cfg.batch_size
    return Batch(torch.randn(B, tr.obs_dim), torch.zeros(B, tr.act_dim), torch.zeros(B),
                 torch.randn(B, tr.obs_dim), torch.ones(B))


def tweak_variants(compile_: bool) -> list[tuple[str, dict]]:
    prec = resolve_precision("auto")
    out = [("fp32 + tw fp32", dict(tweak_precision="fp32")),
           (f"fp32 + tw {prec}", dict(tweak_precision=prec))]
    if compile_:
        out += [(f"compiled fp32 + tw {prec}", dict(tweak_precision=prec, td3_compile=True,
                                                    tweak_compile=True)),
                (f"compiled bf16 + tw {prec} (exp.)",
                 dict(td3_precision="bf16", tweak_precision=prec, td3_compile=True,
                      tweak_compile=True))]
    return out


def bench_tweak(steps: int, learning_starts: int, seed: int, seg_counts: list[int],
                compile_: bool, prefill: int, rounds: int) -> None:
    variants = tweak_variants(compile_)
    print(f"\n== TD3 + reward tweaking on Hopper-v5: steps/s over {steps} steps after "
          f"{learning_starts} random + {WARM} untimed learning steps ({rounds} interleaved "
          "rounds); one tweaker update "
          "(4096 pairs, segments of up to 100 states) every 4 steps. 'natural': segments of "
          f"the real Hopper episodes; 'full': {prefill} synthetic transitions in episodes of "
          f"{EP_LEN} stored first, so (almost) every segment has 100 states ==")
    head = "".join(f"{name:>32}" for name, _ in variants)
    print(f"{'segments':>9}{'lengths':>9}{'mean len':>9}{head}")
    for n in seg_counts:
        for kind in ("natural", "full"):
            runners = {name: _TrainerRunner(_make_trainer(
                steps, learning_starts, seed, tweak=True, n_seg=n,
                prefill=prefill if kind == "full" else 0, **fields))
                for name, fields in variants}
            res = _interleaved(runners, steps, rounds)
            row = [res[name][0] for name, _ in variants]
            lengths = [x for r in runners.values() for x in r.lengths]
            cells = "".join(f"{v:>32.1f}" if i == 0 else f"{f'{v:.1f} ({v / row[0]:.2f}x)':>32}"
                            for i, v in enumerate(row))
            print(f"{n:>9}{kind:>9}{np.mean(lengths):>9.1f}{cells}", flush=True)


def matmul_gflops(repeat: int = 21) -> float:
    """This CPU's plain fp32 matmul GFLOP/s, (25600 x 256) x (256 x 256), one thread (the
    shape of the tweaker's hidden layers at the paper's budget)."""
    a, w = torch.randn(25_600, HIDDEN), torch.randn(HIDDEN, HIDDEN)
    _best, med = _timeit(lambda: a @ w, repeat)
    return 2 * 25_600 * HIDDEN * HIDDEN / med / 1e9


def _budget_point(text: str) -> dict[str, object]:
    """``"12/10"`` (every/subsample), ``"4/0/64x64"`` (and the tweaker's hidden widths) or a
    budget preset's name (``"tweak-1/10"``, :data:`rt.deep.presets.BUDGETS`) -> the flat
    options ``tweak_every``, ``tweak_subsample`` and ``tweak_hidden``."""
    from rt.deep.presets import BUDGETS

    if text in BUDGETS:
        opts = {"tweak_subsample": 0, **BUDGETS[text]}
        return {**opts, "tweak_hidden": tuple(opts.get("tweak_hidden", (HIDDEN,) * 3))}
    every, sub, *width = text.split("/")
    hidden = tuple(int(h) for h in width[0].split("x")) if width else (HIDDEN,) * 3
    return {"tweak_every": int(every), "tweak_subsample": int(sub or 0), "tweak_hidden": hidden}


def bench_budget(steps: int, learning_starts: int, seed: int, points: list[str],
                 prefill: int, rounds: int) -> None:
    """TD3 alone, RT at the paper's budget and at ``points``, fp32, interleaved."""
    from rt.deep.tweaker import flops_per_row

    print(f"\n== tweaker budget on Hopper-v5, fp32: env steps/s over {steps} steps after "
          f"{learning_starts} random + {WARM} untimed learning steps ({rounds} interleaved "
          f"rounds), 'full' segments ({prefill} synthetic transitions in {EP_LEN}-step "
          "episodes stored first), 256 segments of up to 100 states, 4096 pairs, MLP "
          "12-256-256-256-1 unless named; tweaker FLOPs per env step = states evaluated per "
          "update x 6 sum(in x out) / every ==")
    gf = matmul_gflops()
    print(f"cpu: {run_files.cpu_model()}; plain fp32 matmul {gf:.0f} GFLOP/s (one thread)")
    runners: dict[str, object] = {"TD3 alone": _TrainerRunner(_make_trainer(
        steps, learning_starts, seed, tweak=False))}
    for text in ["4/0", *points]:
        opts = _budget_point(text)
        every, sub, hidden = opts["tweak_every"], opts["tweak_subsample"], opts["tweak_hidden"]
        name = f"RT, every {every}, subsample {sub or 'all'}"
        if hidden != (HIDDEN,) * 3:
            name += f", MLP {'-'.join(map(str, hidden))}"
        if opts == _budget_point("4/0"):
            name = "RT, paper budget (every 4, all states)"
        runners[name] = _TrainerRunner(_make_trainer(
            steps, learning_starts, seed, tweak=True, prefill=prefill, tweak_precision="fp32",
            **opts))
    res = _interleaved(runners, steps, rounds)
    td3 = res["TD3 alone"][0]
    print(f"{'variant':<42}{'steps/s':>9}{'/ TD3':>7}{'tweak GFLOP/step':>18}"
          f"{'1M steps, h':>13}")
    for name, (sps, _first) in res.items():
        tr = runners[name].tr  # type: ignore[attr-defined]
        per_step = 0.0  # the states its updates evaluated over the steps since learning began
        if tr.tweaker is not None:
            per_step = tr.tweak_rows * flops_per_row(tr.obs_dim, tr.cfg.tweaker.hidden) / max(
                1, tr.step - learning_starts)
        print(f"{name:<42}{sps:>9.1f}{sps / td3:>7.2f}{per_step / 1e9:>18.3f}"
              f"{1e6 / sps / 3600:>13.1f}", flush=True)


class _StackRunner:
    """K trainers of one config but their seed, advanced together by
    :func:`rt.deep.multiseed.stacked_step` (the K-seed mode of ``rt deep train --seeds``)."""

    def __init__(self, trainers: list[Trainer]) -> None:
        self.trs = trainers
        self.td3 = None

    def _steps(self, k: int) -> float:
        from rt.deep.multiseed import StackedTD3, stacked_step

        if self.td3 is None:
            self.td3 = StackedTD3([t.agent for t in self.trs])
        t0 = time.perf_counter()
        for _ in range(k):
            stacked_step(self.trs, self.td3)
        return time.perf_counter() - t0

    def prepare(self) -> float:
        self._steps(self.trs[0].cfg.start_steps - self.trs[0].step)
        return self._steps(WARM)

    def run(self, k: int) -> float:
        return self._steps(k)


def _seed_trainer(env: str, hidden: tuple[int, ...], batch: int, steps: int,
                  learning_starts: int, seed: int) -> Trainer:
    cfg = TrainConfig.flat(env=env, mode="finite", total_steps=learning_starts + steps + WARM
                           + 10, start_steps=learning_starts, seed=seed, hidden=hidden,
                           batch_size=batch, eval_every=10**9, checkpoint_every=10**9,
                           progress=False)
    return Trainer(cfg, run_dir=None)  # type: ignore[arg-type]  # run_dir unused here


def bench_seeds(steps: int, learning_starts: int, seed: int, ks: list[int],
                rounds: int) -> None:
    """K seeds per process against K single runs on the same core (TD3, no tweaker)."""
    from rt.deep.envs import PUDDLE_ID

    print(f"\n== K seeds in one process (rt deep train --seeds; stacked TD3) against single "
          f"runs, one core: env steps/s summed over the seeds, {steps} steps each after "
          f"{learning_starts} random + {WARM} untimed learning steps ({rounds} interleaved "
          "rounds); K single runs on one core share it, so their summed steps/s is one "
          "run's ==")
    print(f"cpu: {run_files.cpu_model()}")
    print(f"{'networks':<34}{'K':>4}{'single steps/s':>16}{'K-seed steps/s':>16}"
          f"{'ratio':>8}")
    for env, hidden, batch in ((PUDDLE_ID, (64, 64), 128), ("Hopper-v5", (256, 256), 256)):
        for k in ks:
            runners = {"single": _TrainerRunner(_seed_trainer(env, hidden, batch, steps,
                                                              learning_starts, seed)),
                       "stack": _StackRunner([_seed_trainer(env, hidden, batch, steps,
                                                            learning_starts, seed + i)
                                              for i in range(k)])}
            res = _interleaved(runners, steps, rounds)
            one, many = res["single"][0], res["stack"][0] * k
            label = f"{env.split('/')[-1]} {'-'.join(map(str, hidden))}, batch {batch}"
            print(f"{label:<34}{k:>4}{one:>16.1f}{many:>16.1f}{many / one:>8.2f}", flush=True)


def profile_updates(n_seg: int) -> None:
    """torch.profiler tables (self CPU time) of the updates, 3 tweaker / 50 TD3 calls each."""
    from torch.profiler import profile

    from rt.deep.buffer import Batch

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
    agents = {f"TD3Agent.update {p} {'compiled' if c else 'eager'}":
              TD3Agent(d, 3, TD3Config(precision=p, compile=c))
              for p, c in (("fp32", False), ("fp32", True), ("bf16", True))}
    cases = [
        ("reference tweaker_update", 3,
         lambda i: tweaker_update(tw, opt, segs, 0.99, 4096, gen)),
        ("tweaker_update bf16", 3,
         lambda i: tweaker_update(tw, opt, segs, 0.99, 4096, gen, precision="bf16")),
        ("tweaker_update bf16 compiled", 3,
         lambda i: tweaker_update(tw, opt, segs, 0.99, 4096, gen, precision="bf16",
                                       compile=True)),
    ] + [(name, 50, lambda i, a=a: a.update(batch, 0.99, update_actor=i % 2 == 0,
                                             generator=gen)) for name, a in agents.items()]
    for name, n, fn in cases:
        for i in range(4):
            fn(i)
        t0 = time.perf_counter()
        with profile() as prof:
            for i in range(n):
                fn(i)
        per_call = (time.perf_counter() - t0) / n * 1e3
        print(f"\n== profile: {name}, {n} calls, {per_call:.2f} ms per call under the profiler ==")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def bench_distinct(repeat: int, sizes: tuple[int, ...] = (4000, 12000, 20000)) -> None:
    """The paper's tweaker update (256 segments of up to 100 states, 4096 pairs, MLP
    3-256-256-256-1) on testbed-shaped buffers (episodes of T = 100 states, so every segment
    is a suffix of its episode) of ``sizes`` states, as between a testbed run's warm-up
    (4k) and its end (20k): r~ on every occurrence of a state against r~ once per distinct
    state (``rt.deep.rows.unique_states``), in one process, interleaved."""
    from rt.deep import rows as rows_mod
    from rt.deep import tweaker as twm
    from rt.deep.buffer import EpisodeReplayBuffer

    print("\nDistinct states (paper tweaker, testbed-shaped buffer; ms per update, median "
          f"of {repeat}; rows = states r~ is evaluated on)")
    print(f"{'buffer':>8} {'per occurrence':>16} {'rows':>7} {'distinct':>10} {'rows':>7} "
          f"{'speed-up':>9}")
    real = rows_mod.unique_states
    for size in sizes:
        buf = EpisodeReplayBuffer(3, 2, max(sizes), time_feature=True, time_limit=100)
        rng = np.random.default_rng(0)
        buf.obs[:size] = rng.standard_normal((size, 3)).astype(np.float32)
        buf.reward[:size] = rng.standard_normal(size)
        buf.episode[:size] = np.arange(size) // 100
        buf.total = buf.size = size
        segs = [buf.sample_segments(256, 100, rng) for _ in range(repeat)]
        times: dict[bool, list[float]] = {False: [], True: []}
        rows: dict[bool, float] = {}
        nets = {}
        for distinct in (False, True):
            torch.manual_seed(0)
            net = twm.RewardTweaker(3, (256, 256, 256))
            nets[distinct] = (net, torch.optim.Adam(net.parameters(), 3e-4),
                              torch.Generator().manual_seed(0))
        try:
            for i, sg in enumerate([segs[0], *segs]):  # the first: warm-up, not timed
                for distinct in (False, True):
                    rows_mod.unique_states = real if distinct else (lambda p: (p, None))
                    net, opt, gen = nets[distinct]
                    t0 = time.perf_counter()
                    st = twm.tweaker_update(net, opt, sg, 0.5, 4096, gen)
                    if i:
                        times[distinct].append(time.perf_counter() - t0)
                        rows[distinct] = rows.get(distinct, 0) + st.rows / repeat
        finally:
            rows_mod.unique_states = real
        a, b = (1e3 * float(np.median(times[k])) for k in (False, True))
        print(f"{size:>8} {a:>14.0f} ms {rows[False]:>7.0f} {b:>8.0f} ms {rows[True]:>7.0f} "
              f"{a / b:>8.2f}x")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", nargs="+",
                   default=["tweaker", "td3", "tweak", "compile", "budget", "seeds"],
                   choices=["tweaker", "td3", "tweak", "compile", "profile", "budget",
                            "seeds", "distinct"])
    p.add_argument("--steps", type=int, default=3000, help="timed env steps per TD3 variant")
    p.add_argument("--tweak-steps", type=int, default=400,
                   help="timed env steps per TD3 + tweaker variant")
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--segments", type=int, default=256, help="tweaker micro-benchmark size")
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                   help="also time the compiled variants (default: yes)")
    p.add_argument("--prefill", type=int, default=60_000,
                   help="synthetic transitions stored before the 'full'-segment tweak runs")
    p.add_argument("--cold-cache", action="store_true",
                   help="fresh TORCHINDUCTOR_CACHE_DIR: the first compile times are cold")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budgets", nargs="+", default=["12/10", "4/10", "4/25"],
                   help="cheaper tweaker budgets of --parts budget: every/subsample, "
                   "every/subsample/HxW (the tweaker's hidden widths) or a budget preset")
    p.add_argument("--ks", nargs="+", type=int, default=[4, 10],
                   help="seeds per process of --parts seeds")
    p.add_argument("--rounds", type=int, default=5,
                   help="interleaved timing rounds of the end-to-end variants")
    args = p.parse_args()
    if "td3" in args.parts and importlib.util.find_spec("stable_baselines3") is None:
        print(f"benchmarks/deep.py --parts td3 compares with Stable-Baselines3. {MISSING}; or "
              "leave the comparison out: --parts tweaker tweak compile", file=sys.stderr)
        return 2
    if args.cold_cache:
        import tempfile

        os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="rt-inductor-")
    for name in ("steps", "tweak_steps", "learning_starts", "segments", "repeat", "prefill",
                 "rounds"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)}, expected >= 1")
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, python {platform.python_version()}, "
          f"{run_files.cpu_model()}, threads {torch.get_num_threads()}, "
          f"AMX bf16: {has_amx_bf16()}, load average {os.getloadavg()}")
    if "tweaker" in args.parts:
        bench_tweaker(args.segments, 100, 12, args.repeat)
    tune_allocator()  # all end-to-end variants run with the tuned allocator
    if "td3" in args.parts:
        bench_td3(args.steps, args.learning_starts, args.seed, args.compile, args.rounds)
    if "tweak" in args.parts:
        bench_tweak(args.tweak_steps, args.learning_starts, args.seed, [256, 64, 32],
                    args.compile, args.prefill, args.rounds)
    if "compile" in args.parts:
        bench_compile()
    if "budget" in args.parts:
        bench_budget(args.tweak_steps, args.learning_starts, args.seed, args.budgets,
                     args.prefill, args.rounds)
    if "seeds" in args.parts:
        bench_seeds(args.steps, args.learning_starts, args.seed, args.ks, args.rounds)
    if "distinct" in args.parts:
        bench_distinct(args.repeat)
    if "profile" in args.parts:
        profile_updates(args.segments)
    print(f"\nload average at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
