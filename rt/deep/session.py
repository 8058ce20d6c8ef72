"""The run folder around the training loop, for one run (:func:`rt.deep.train.train`) or
each of K stacked seeds (:func:`rt.deep.multiseed.train_seeds`).

* :func:`open_run`: under the folder's lock, a fresh run prepares the folder and writes
  ``config.json``; a resume checks the folder and loads the checkpoint;
* :func:`open_writer`: the TensorBoard writer (events after the resumed step purged);
* :func:`after_step`: evaluate, log and checkpoint when due;
* :func:`finish_run`: the last checkpoint, ``last_actor.pt``, ``final.json``, ``timing.json``;
* :func:`signals_as_flag`: SIGTERM / SIGINT as a flag the loop reads (it then checkpoints).

The functions take the run's :class:`rt.deep.train.Trainer`.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rt.config import flatten
from rt.deep import atomic, checkpoints, run_files, runs
from rt.deep.config import RUN_ONLY, TrainConfig

if TYPE_CHECKING:
    from rt.deep.train import Trainer

__all__ = ["TRAIN_SCALARS", "after_step", "finish_run", "open_run", "open_writer",
           "signals_as_flag"]


def _hparam_table(cfg: TrainConfig) -> str:
    rows = "\n".join(f"|{k}|{v}|" for k, v in flatten(cfg).items())
    return "|param|value|\n|-|-|\n" + rows


def open_run(trainer: Trainer, cfg: TrainConfig, run_dir: Path) -> bool:
    """The run folder's start, under its lock: a resume checks the folder and loads the
    checkpoint (rows of ``evals.csv`` written after it are dropped); a fresh run prepares the
    folder and writes ``config.json``. Returns True if the run had already finished (nothing
    to do)."""
    atomic.remove_stale_temporaries(run_dir)
    if not cfg.run.resume:
        runs.prepare_fresh(run_dir, cfg.run.overwrite)
        run_files.write_config(run_dir, cfg)
        return False
    run_files.check_resumable(run_dir, cfg, ignore=RUN_ONLY)
    if (run_dir / runs.FINAL).exists():
        print(f"[rt] {run_dir} already finished; nothing to resume", file=sys.stderr)
        return True
    if not (run_dir / runs.CHECKPOINT).exists() and (run_dir / runs.PREVIOUS).exists():
        prev = run_dir / runs.PREVIOUS
        raise checkpoints.CheckpointError(
            f"--resume: no {runs.CHECKPOINT} in {run_dir}, but {prev} is there (one "
            f"checkpoint interval older): `mv {prev} {run_dir / runs.CHECKPOINT}` and "
            "--resume again; --overwrite would delete it and start afresh")
    if not (run_dir / runs.CHECKPOINT).exists():
        raise checkpoints.CheckpointError(
            f"--resume: no {runs.CHECKPOINT} in {run_dir} (the run stopped before its "
            "first checkpoint, or it was deleted): start it afresh with --overwrite")
    trainer.eval_seeding = run_files.read_eval_seeding(run_dir)
    state, trainer.resume_state = trainer.resume_state, None
    trainer.load_state_dict(state or checkpoints.load(run_dir / runs.CHECKPOINT))
    run_files.write_evals(run_dir, trainer.evals)  # drop rows written after the checkpoint
    warning = run_files.record_resume(run_dir, trainer.step, cfg)
    if warning:
        print(f"[rt] warning: {warning}", file=sys.stderr)
    return False


def open_writer(trainer: Trainer, cfg: TrainConfig, run_dir: Path):
    """The run's TensorBoard writer (events after the resumed step purged) and the title of
    its learning-curve plot."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir / runs.TB), purge_step=trainer.step or None)
    if not cfg.run.resume:
        writer.add_text("hyperparameters", _hparam_table(cfg))
    tag = " +RT" if cfg.tweak else (" +frozen r~" if cfg.reward_from else "")
    return writer, f"{cfg.env} gamma={cfg.gamma} {cfg.mode}{tag}"


def finish_run(trainer: Trainer, writer, final: dict) -> None:
    """The end of a finished run: the last checkpoint, ``last_actor.pt``, ``final.json``
    (written last: its presence means "finished") and ``timing.json``."""
    run_dir = trainer.run_dir
    trainer.save_checkpoint()
    # the last policy and r~ without the replay buffer: a finished run can be used (and
    # kept, e.g. in git) without checkpoint.pt
    checkpoints.save_atomic(trainer.policy_state(trainer.evals[-1]["return_mean"]),
                     run_dir / runs.LAST)
    if trainer.tweak_opt is not None:  # the tweaker's compute (rt.deep.tweaker.flops_per_row)
        final["tweak_rows"] = trainer.tweak_rows
    run_files.write_json(run_dir / runs.FINAL, final)  # last: its presence means "finished"
    seconds = trainer.elapsed()  # nan for a run resumed from a migrated checkpoint of before it
    if math.isfinite(seconds):  # apart from final.json, which stays a function of the seed
        run_files.write_json(run_dir / runs.TIMING, {
            "train_seconds": seconds, "steps": trainer.step,
            "steps_per_second": trainer.step / max(seconds, 1e-9),
            "seeds_in_process": trainer.seeds_in_process})
    writer.add_scalar("final/best_mean", final["best"]["mean"], trainer.step)
    writer.add_scalar("final/last_mean", final["last"]["mean"], trainer.step)
    writer.close()


#: Columns of an evaluation row that are training diagnostics (the last TD3 / tweaker
#: update), logged under TensorBoard's ``train/``; the others under ``eval/``.
TRAIN_SCALARS = frozenset({"critic_loss", "q1", "tweak_loss", "episodes"})


def after_step(trainer: Trainer, writer, bar, title: str, t0: float, s0: int) -> None:
    """What follows an environment step of the loop: evaluate / checkpoint when due."""
    cfg, run_dir = trainer.cfg, trainer.run_dir
    if trainer.step % cfg.run.eval_every == 0 or trainer.step == cfg.total_steps:
        row = trainer.evaluate_now()
        run_files.write_evals(run_dir, trainer.evals)
        run_files.plot_learning_curve(run_dir, trainer.evals, title)
        sps = (trainer.step - s0) / max(time.perf_counter() - t0, 1e-9)
        for k, v in row.items():
            if k != "step" and not math.isnan(v):
                writer.add_scalar(f"{'train' if k in TRAIN_SCALARS else 'eval'}/{k}", v,
                                  trainer.step)
        if trainer.recent_episodes:
            rets, lens = zip(*trainer.recent_episodes, strict=True)
            writer.add_scalar("rollout/ep_rew_mean", float(np.mean(rets)), trainer.step)
            writer.add_scalar("rollout/ep_len_mean", float(np.mean(lens)), trainer.step)
        writer.add_scalar("charts/steps_per_second", sps, trainer.step)
        bar.set_postfix(ret=f"{row['return_mean']:.1f}", best=f"{trainer.best:.1f}")
    if trainer.step % cfg.run.checkpoint_every == 0:
        trainer.save_checkpoint()


@contextlib.contextmanager
def signals_as_flag():
    """While training, SIGTERM and SIGINT append their number to the yielded list instead of
    killing the process; the loop then writes a checkpoint and returns (main thread only)."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield caught
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

