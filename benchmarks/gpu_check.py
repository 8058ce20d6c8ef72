"""Steps/s of ``rt deep train`` on Hopper-v5 with reward tweaking, per device, side by side.

The short GPU check of issue "Studies at scale": a few thousand Hopper steps with tweaking at
the paper's settings (TD3 256-256, batch 256; tweaker 256-256-256 trained every 4 steps on
256 segments of up to 100 states with 4096 pairs), r~ in the critic target from the first
update, on each device asked for (default: ``cpu``, and ``cuda`` when available), in one
process. Prints env steps/s over the learning steps and the ratio to the first device.

    python benchmarks/gpu_check.py                      # cpu (and cuda if present)
    python benchmarks/gpu_check.py --devices cpu cuda --steps 4000 --start 1000

Record results with the command in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def steps_per_second(device: str, steps: int, start: int, compile_: bool) -> float:
    """Learning-phase env steps/s of one short tweaking run on ``device``."""
    from rt.deep.config import TrainConfig
    from rt.deep.train import train

    with tempfile.TemporaryDirectory() as tmp:
        common = dict(env="Hopper-v5", gamma=0.97, tweak=True, start_steps=start,
                      tweak_warmup=start, eval_every=10 * steps, final_episodes=0,
                      checkpoint_every=10 * steps, progress=False, device=device,
                      td3_compile=compile_, tweak_compile=compile_)
        # time the random phase alone, then the whole run: the difference is learning
        t0 = time.perf_counter()
        train(TrainConfig.flat(**common, total_steps=start, run_dir=str(Path(tmp) / "a")))
        t_random = time.perf_counter() - t0
        t0 = time.perf_counter()
        train(TrainConfig.flat(**common, total_steps=start + steps,
                               run_dir=str(Path(tmp) / "b")))
        t_all = time.perf_counter() - t0
    return steps / max(t_all - t_random, 1e-9)


def main(argv: list[str] | None = None) -> None:
    import torch

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", nargs="+", default=None)
    p.add_argument("--steps", type=int, default=3000, help="learning steps timed")
    p.add_argument("--start", type=int, default=1000, help="random steps before learning")
    p.add_argument("--compile", action="store_true", help="--td3-compile --tweak-compile")
    args = p.parse_args(argv)
    devices = args.devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    print(f"torch {torch.__version__}, cuda available: {torch.cuda.is_available()}"
          + (f" ({torch.cuda.get_device_name(0)})" if torch.cuda.is_available() else ""))
    first = None
    for dev in devices:
        sps = steps_per_second(dev, args.steps, args.start, args.compile)
        first = first or sps
        print(f"{dev:>6}: {sps:7.1f} steps/s  ({sps / first:.2f}x {devices[0]})", flush=True)


if __name__ == "__main__":
    main()
