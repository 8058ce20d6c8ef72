"""The options of ``rt deep train``, and nothing else: torch-free.

:class:`TD3Config` (TD3's hyper-parameters), :class:`TweakerConfig` (r~ and its ranking
updates), :class:`RunConfig` (where a run writes, how often it evaluates) and
:class:`TrainConfig`, which nests the three and is flat on the command line
(:mod:`rt.config`). Each validates its fields when built: bad input is a ``ValueError``
naming the field and its value.

This module imports neither torch nor any module that does (``tests/test_imports.py``): a
command that only reads or checks a config (``--help``, a sweep's plan, a report, loading a
run's ``config.json``) does not pay torch's import. The training loop is
:mod:`rt.deep.train`, TD3 :mod:`rt.deep.td3`, the tweaker :mod:`rt.deep.tweaker`; each
imports its config from here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rt.config import (
    MAX_BATCH,
    MAX_EPISODES,
    MAX_SEED,
    MAX_STEPS,
    MAX_WIDTH,
    check_int,
    check_range,
    flatten,
    from_flat,
    leaves,
    to_argv,
)
from rt.deep import runs
from rt.deep.device import DEVICES
from rt.deep.envs import MODES, check_mode

__all__ = ["COMBINES", "PAIRINGS", "PRECISIONS", "RUN_ONLY", "TD3_PRECISIONS", "TIME_LABELS",
           "RunConfig", "TD3Config", "TrainConfig", "TweakerConfig"]


def _h(text: str, **kw) -> dict:
    return {"help": text, **kw}


# ----------------------------------------------------------------------------- TD3
#: The values of ``--td3-precision``.
TD3_PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
#: ``--td3-compile``'s help (``docs/benchmarks.md``: Hopper-v5, one thread, 2026-12-15).
COMPILE_HELP = (
    "torch.compile the TD3 update step (first call 25-55 s cold, 5-13 s with a warm inductor "
    "cache; Hopper steps/s about 1.5x Stable-Baselines3's in fp32 and 2.2x with "
    "--td3-precision bf16, against about 1.15x and 1.4x uncompiled)")


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters (defaults: the TD3 paper's and sfujim/TD3's) and how to compute.

    Attributes
    ----------
    hidden : hidden layer widths of actor and critics.
    lr : Adam step size of actor and critics.
    tau : Polyak rate of the target networks, ``theta' <- tau theta + (1 - tau) theta'``.
    policy_noise, noise_clip : target policy smoothing ``clip(N(0, policy_noise), +-noise_clip)``.
    policy_delay : one actor (and target) update per ``policy_delay`` critic updates (the
        caller passes ``update_actor``).
    expl_noise : std of the Gaussian exploration noise (drawn by the training loop).
    precision : ``"fp32"`` or ``"bf16"`` (autocast, fp32 master weights and Adam).
    compile : ``torch.compile`` the update step.

    The ``help`` metadata is the command line's (``rt deep train``, via :mod:`rt.config`).
    Every field is validated; a ``ValueError`` names the field and its value.
    """

    hidden: tuple[int, ...] = field(default=(256, 256), metadata=_h("actor / critic widths"))
    lr: float = field(default=3e-4, metadata=_h("actor and critic Adam learning rate"))
    tau: float = field(default=0.005, metadata=_h("target network Polyak rate"))
    policy_noise: float = field(default=0.2, metadata=_h("target policy smoothing noise std"))
    noise_clip: float = field(default=0.5, metadata=_h("target policy noise clip"))
    policy_delay: int = field(default=2, metadata=_h("critic updates per actor update"))
    expl_noise: float = field(default=0.1, metadata=_h("exploration noise std (action units)"))
    precision: str = field(default="fp32", metadata=_h(
        "TD3 arithmetic: fp32, or bf16 autocast with fp32 master weights and Adam "
        "(experimental: not shown to learn as well; gradients differ ~5%)",
        choices=TD3_PRECISIONS))
    compile: bool = field(default=False, metadata=_h(COMPILE_HELP))

    def __post_init__(self) -> None:
        if not isinstance(self.hidden, (tuple, list)) or len(self.hidden) == 0:
            raise ValueError(f"hidden={self.hidden!r}, expected a non-empty tuple of widths")
        for h in self.hidden:
            check_int("hidden", h, 1, MAX_WIDTH)
        object.__setattr__(self, "hidden", tuple(self.hidden))
        check_range("lr", self.lr, 0.0, low_open=True)
        check_range("tau", self.tau, 0.0, 1.0, low_open=True)
        for name in ("policy_noise", "noise_clip", "expl_noise"):
            check_range(name, getattr(self, name), 0.0)
        check_int("policy_delay", self.policy_delay, 1, MAX_STEPS)
        if self.precision not in TD3_PRECISIONS:
            raise ValueError(f"td3_precision={self.precision!r}, expected one of "
                             f"{TD3_PRECISIONS}")
        if not isinstance(self.compile, bool):
            raise ValueError(f"td3_compile={self.compile!r}, expected True or False")


# ----------------------------------------------------------------------------- r~
#: Arithmetic of the tweaker's update (:func:`rt.deep.cpu.resolve_precision`).
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16")
#: Which sub-trajectories a ranking pair may join (:class:`rt.deep.pairs.PairSampler`).
PAIRINGS: tuple[str, ...] = ("paper", "equal-length", "same-time", "start")
#: How the critic target uses r~ (:func:`rt.deep.tweaker.reward_as_used`).
COMBINES: tuple[str, ...] = ("replace", "add")
#: Remaining-time feature of the segments' states (``EpisodeReplayBuffer.sample_segments``).
TIME_LABELS: tuple[str, ...] = ("relabel", "true")


@dataclass(frozen=True)
class TweakerConfig:
    """Options of the reward tweaker r~ and its ranking updates (paper Sec. 4, appendix).

    On the command line of ``rt deep train`` each field has the prefix ``tweak``
    (``--tweak-lr``); whether r~ is learned at all is ``--tweak``.
    """

    every: int = field(default=4, metadata=_h("env steps between tweaker updates"))
    segments: int = field(default=256, metadata=_h("segments per tweaker update"))
    max_len: int = field(default=100, metadata=_h("max states per segment (L)"))
    pairs: int = field(default=4096, metadata=_h("ranking pairs per tweaker update"))
    lr: float = field(default=3e-4, metadata=_h("tweaker Adam learning rate"))
    hidden: tuple[int, ...] = field(default=(256, 256, 256), metadata=_h("tweaker widths"))
    warmup: int = field(default=50_000, metadata=_h(
        "env step from which r~(s_t) replaces r_t in the critic target"))
    holdout_every: int = field(default=10, metadata=_h(
        "every k-th episode is held out of the tweaker's training; its segments give the "
        "held-out ranking diagnostics (0: no hold-out, diagnostics on training data)"))
    precision: str = field(default="auto", metadata=_h(
        "tweaker update arithmetic: auto (bf16 autocast where the CPU has AMX, else fp32), "
        "fp32 (bit-identical to the reference update) or bf16 (forced)", choices=PRECISIONS))
    compile: bool = field(default=False, metadata=_h(
        "torch.compile the bf16 tweaker MLP (about 15 s cold, 4 s with a warm inductor cache; "
        "no effect in fp32; see docs/benchmarks.md)"))
    weight_decay: float = field(default=0.0, metadata=_h(
        "Adam weight decay (L2 added to the gradient) of the tweaker; 0 is the paper's "
        "(unstated), the authors' code uses 1e-3 (preset rt-authors)"))
    pairing: str = field(default="paper", metadata=_h(
        "which sub-trajectories a ranking pair compares: paper (any segments i, j and offsets "
        "n, m, eq. (loss)), equal-length (suffixes of equal length), same-time (suffixes that "
        "start at the same remaining-time feature, i.e. the same time step t; needs mode "
        "finite), start (whole segments, offset 0, as the authors' code)", choices=PAIRINGS))
    bound: float = field(default=0.0, metadata=_h(
        "B > 0: r~(s) = B tanh(f(s) / B), |r~| <= B, also inside the ranking loss; "
        "0: unbounded r~ = f(s) (paper)"))
    standardize: bool = field(default=False, metadata=_h(
        "in the critic target, standardize r~ on each TD3 batch to the batch's mean and std "
        "of r (a constant r~ becomes the batch mean of r); default off (paper)"))
    combine: str = field(default="replace", metadata=_h(
        "critic reward: replace (r~ replaces r, paper) or add (r + beta r~)", choices=COMBINES))
    beta: float = field(default=1.0, metadata=_h(
        "weight of r~ in r + beta r~ (tweak_combine add); must stay 1 with replace (paper)"))
    subsample: int = field(default=0, metadata=_h(
        "m > 0: r~ is evaluated on m states drawn uniformly (without replacement) from each "
        "segment, each weighted L/m, an unbiased estimate of every suffix sum "
        "(rt.deep.tweaker.subsample_states); 0: every state (paper). Cuts the tweaker's "
        "FLOPs by about L/m"))
    time_labels: str = field(default="relabel", metadata=_h(
        "remaining-time feature of the segments r~ is trained on: relabel (as if the time "
        "limit fell after the segment's last state, paper appendix) or true (the stored "
        "remaining time, the one r~ is applied at)", choices=TIME_LABELS))

    def __post_init__(self) -> None:
        check_int("tweak_every", self.every, 1, MAX_STEPS)
        for name in ("segments", "max_len", "pairs"):
            check_int(f"tweak_{name}", getattr(self, name), 1, MAX_BATCH)
        for name in ("warmup", "holdout_every"):
            check_int(f"tweak_{name}", getattr(self, name), 0, MAX_STEPS)
        check_range("tweak_lr", self.lr, 0.0, low_open=True)
        if not isinstance(self.hidden, tuple):
            raise ValueError(f"tweak_hidden={self.hidden!r}, expected a tuple of widths")
        for h in self.hidden:
            check_int("tweak_hidden", h, 1, MAX_WIDTH)
        if self.precision not in PRECISIONS:
            raise ValueError(f"tweak_precision={self.precision!r}, expected one of {PRECISIONS}")
        if not isinstance(self.compile, bool):
            raise ValueError(f"tweak_compile={self.compile!r}, expected True or False")
        check_range("tweak_weight_decay", self.weight_decay, 0.0)
        check_range("tweak_bound", self.bound, 0.0)
        check_range("tweak_beta", self.beta, 0.0)
        for name, value, allowed in (("tweak_pairing", self.pairing, PAIRINGS),
                                     ("tweak_combine", self.combine, COMBINES),
                                     ("tweak_time_labels", self.time_labels, TIME_LABELS)):
            if value not in allowed:
                raise ValueError(f"{name}={value!r}, expected one of {allowed}")
        if not isinstance(self.standardize, bool):
            raise ValueError(f"tweak_standardize={self.standardize!r}, expected True or False")
        if self.combine == "replace" and self.beta != 1.0:
            raise ValueError(f"tweak_beta={self.beta!r} with tweak_combine='replace': beta "
                             "weighs r~ only with tweak_combine='add'")
        if self.combine == "add" and self.beta == 0.0:
            raise ValueError("tweak_combine='add' with tweak_beta=0.0: r~ would not enter the "
                             "critic's reward (r + 0 r~ = r); drop --tweak or choose beta > 0"
                             + (f" (tweak_bound={self.bound!r} is then unused too)"
                                if self.bound else ""))
        check_int("tweak_subsample", self.subsample, 0, MAX_BATCH)
        if self.subsample > self.max_len:
            raise ValueError(f"tweak_subsample={self.subsample} is larger than the segments "
                             f"(tweak_max_len={self.max_len}): choose m <= {self.max_len}, "
                             "or 0 for every state")
        if self.pairing == "equal-length" and self.max_len == 1:
            raise ValueError("tweak_pairing='equal-length' with tweak_max_len=1: every "
                             "suffix has length 1, so the pairing restricts nothing; use "
                             "tweak_pairing='paper' or tweak_max_len > 1")


# ----------------------------------------------------------------------------- a run
@dataclass(frozen=True)
class RunConfig:
    """Where a run writes, how often it evaluates and checkpoints, how it shows progress."""

    run_dir: str = field(default="", metadata=_h(
        "run folder", default_text="runs/<env>-<td3|rt>-g<gamma>[-h<hash of the other "
        "non-default options>]-s<seed>"))
    resume: bool = field(default=False, metadata=_h("continue from run_dir/checkpoint.pt"))
    overwrite: bool = field(default=False, metadata=_h(
        "start afresh in a run_dir that holds a run, deleting its files"))
    eval_every: int = field(default=5000, metadata=_h("evaluate every this many steps"))
    eval_episodes: int = field(default=10, metadata=_h("deterministic episodes per evaluation"))
    final_episodes: int = field(default=100, metadata=_h(
        "episodes of the final re-evaluation of the best and of the last policy"))
    checkpoint_every: int = field(default=50_000, metadata=_h("full checkpoint every k steps"))
    threads: int = field(default=1, metadata=_h("torch threads"))
    progress: bool = field(default=True, metadata=_h("show a tqdm progress bar"))
    device: str = field(default="auto", metadata=_h(
        "where TD3, the tweaker and the replay batches compute: auto (cuda if "
        "torch.cuda.is_available(), else cpu), cpu, cuda (or cuda:<i>); the CPU's numbers do "
        "not depend on it, a GPU's agree with them up to float rounding"))

    def __post_init__(self) -> None:
        for name in ("eval_every", "checkpoint_every"):
            check_int(name, getattr(self, name), 1, MAX_STEPS)
        check_int("eval_episodes", self.eval_episodes, 1, MAX_EPISODES)
        check_int("final_episodes", self.final_episodes, 0, MAX_EPISODES)
        check_int("threads", self.threads, 1, 1024)
        if not isinstance(self.device, str) or not (
                self.device in DEVICES or self.device.startswith("cuda:")):
            raise ValueError(f"device={self.device!r}, expected one of {DEVICES} or cuda:<i>")
        if self.resume and self.overwrite:
            raise ValueError("resume=True and overwrite=True: choose one")


#: Options that say where and how a run is shown, not what it computes: they may differ
#: between a run and its resume, and they do not enter the default folder name.
RUN_ONLY = ("run_dir", "resume", "overwrite", "progress", "device")


#: The nested sections of :class:`TrainConfig` (objects of ``config.json``'s ``config``).
_SECTIONS = ("td3", "tweaker", "run")


@dataclass(frozen=True)
class TrainConfig:
    """All options of ``rt deep train`` (defaults: TD3 paper and reward-tweaking appendix).

    Nested: ``td3`` (:class:`TD3Config`, flags without prefix, e.g. ``--lr``, but
    ``--td3-precision`` / ``--td3-compile``), ``tweaker`` (:class:`TweakerConfig`, flags
    ``--tweak-*``) and ``run``
    (:class:`RunConfig`, flags without prefix). From Python with the flags' names:
    ``TrainConfig.flat(gamma=0.9, lr=1e-3, tweak_lr=1e-5, run_dir="runs/x")``.
    """

    env: str = field(default="Hopper-v5", metadata=_h("gymnasium environment id"))
    gamma: float = field(default=0.99, metadata=_h("discount of the TD3 critic"))
    mode: str = field(default="finite", metadata=_h(
        "finite: time limit ends the return, remaining time in the state (paper); "
        "infinite: time limit bootstraps, no time feature (sfujim TD3)", choices=MODES))
    total_steps: int = field(default=1_000_000, metadata=_h("environment steps"))
    seed: int = field(default=0, metadata=_h("random seed (>= 0)"))
    start_steps: int = field(default=25_000, metadata=_h(
        "uniformly random actions before this step; learning starts here"))
    batch_size: int = field(default=256, metadata=_h("TD3 minibatch size"))
    buffer_size: int = field(default=1_000_000, metadata=_h("replay capacity (transitions)"))
    tweak: bool = field(default=False, metadata=_h("learn r~ and use it in the critic target"))
    alive_bonus: float = field(default=0.0, metadata=_h(
        "control: the critic learns from r + c per step (a survival bonus, no r~); the logged "
        "and evaluated returns stay those of r; not with --tweak or --reward-from; 0: off "
        "(paper)"))
    reward_scale: float = field(default=1.0, metadata=_h(
        "control: the critic learns from reward_scale * r + alive_bonus; 0 with an alive "
        "bonus c is a constant reward c that ignores r (what an r~ that is only a "
        "time cost, c < 0, or only a survival bonus, c > 0, amounts to); not with --tweak or "
        "--reward-from; 1: off (paper)"))
    reward_from: str = field(default="", metadata=_h(
        "a finished tweaking run's folder: train a fresh agent on its frozen r~ (the tweaker "
        "of --reward-from-which, its widths from that run's config) from the first update, with "
        "no tweaker updates, so the --tweak-* options are unused; the env and mode must be "
        "the run's"))
    reward_from_which: str = field(default="best", metadata=_h(
        "with --reward-from: best (the r~ saved with the best checkpoint's actor) or last (the "
        "r~ at the end of that run: last_actor.pt, else its last checkpoint)",
        choices=("best", "last")))
    td3: TD3Config = field(default_factory=TD3Config, metadata={
        "prefix": "", "flags": {"precision": "td3_precision", "compile": "td3_compile"}})
    tweaker: TweakerConfig = field(default_factory=TweakerConfig, metadata={"prefix": "tweak"})
    run: RunConfig = field(default_factory=RunConfig, metadata={"prefix": ""})

    def __post_init__(self) -> None:
        if not isinstance(self.env, str) or not self.env:
            raise ValueError(f"env={self.env!r}, expected a gymnasium environment id")
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_mode(self.mode)
        check_int("total_steps", self.total_steps, 1, MAX_STEPS)
        check_int("buffer_size", self.buffer_size, 1, MAX_STEPS)
        check_int("batch_size", self.batch_size, 1, MAX_BATCH)
        check_int("start_steps", self.start_steps, 0, MAX_STEPS)
        check_int("seed", self.seed, 0, MAX_SEED)
        if not isinstance(self.tweak, bool):
            raise ValueError(f"tweak={self.tweak!r}, expected True or False")
        check_range("alive_bonus", self.alive_bonus)
        if self.reward_from_which not in ("best", "last"):
            raise ValueError(f"reward_from_which={self.reward_from_which!r}, expected 'best' "
                             "or 'last'")
        check_range("reward_scale", self.reward_scale)
        other = "tweak=True" if self.tweak else f"reward_from={self.reward_from!r}"
        if self.alive_bonus and (self.tweak or self.reward_from):
            raise ValueError(f"alive_bonus={self.alive_bonus!r} with {other}: the alive bonus "
                             "is the control of reward tweaking (TD3 on r + c), not a term "
                             "added to r~; use --tweak-combine add for r + beta r~")
        if self.reward_scale != 1.0 and (self.tweak or self.reward_from):
            raise ValueError(f"reward_scale={self.reward_scale!r} with {other}: the reward "
                             "scale is a control of reward tweaking (TD3 on k r + c), not a "
                             "scale of r~; use --tweak-combine add with --tweak-beta")
        if self.reward_scale == 0.0 and not self.alive_bonus:
            raise ValueError("reward_scale=0.0 with alive_bonus=0.0: the critic's reward would "
                             "be 0 everywhere; set alive_bonus=c for a constant reward c")
        for name, cls in (("td3", TD3Config), ("tweaker", TweakerConfig), ("run", RunConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name}={getattr(self, name)!r}, expected a {cls.__name__}")
        if self.tweak and self.tweaker.pairing == "same-time" and self.mode != "finite":
            raise ValueError(f"tweak_pairing='same-time' with mode={self.mode!r}: the states "
                             "have no remaining-time feature; use mode='finite' or another "
                             "pairing")

    @classmethod
    def flat(cls, **options) -> TrainConfig:
        """Build from the command line's option names (``hidden``, ``tweak_lr``, ``run_dir``)."""
        return from_flat(cls, options)

    def replace(self, **options) -> TrainConfig:
        """A copy with some options changed, by their flat names (``cfg.replace(resume=True)``)."""
        return from_flat(type(self), {**flatten(self), **options})

    @classmethod
    def from_saved(cls, saved: dict) -> TrainConfig:
        """The config of a ``config.json``: nested, the sections ``td3``, ``tweaker``, ``run``
        (the flat configs of earlier versions are rewritten by ``rt deep migrate``,
        :mod:`rt.deep.commands.migrate`). Options missing from the file count as their
        default; an unknown one raises ``ValueError`` naming it, and so does a config missing
        one of the sections (every nested config was written with all three) or holding one
        that is not an object."""
        if not isinstance(saved, dict):
            raise ValueError(f"saved config is {type(saved).__name__} {str(saved)[:60]!r}, "
                             "expected an object of options")
        sections = _SECTIONS
        for name in sections:
            if name not in saved:
                flat = not any(s in saved for s in sections)
                raise ValueError(f"saved config has no {name!r} section (a nested config has "
                                 f"the sections {', '.join(map(repr, sections))})"
                                 + ("; a flat config of an earlier rt: `rt deep migrate RUN` "
                                    "rewrites it" if flat else ""))
            if not isinstance(saved[name], dict):
                raise ValueError(f"saved config's {name!r} section is {saved[name]!r}, "
                                 "expected an object of options")
        flat, used = {}, set()
        for leaf in leaves(cls):
            d = saved
            for name in leaf.path[:-1]:
                d = d.get(name, {})
            if leaf.path[-1] in d:
                flat[leaf.flat] = d[leaf.path[-1]]
            used.add(leaf.path[0])
        unknown = set(saved) - used
        if unknown:
            raise ValueError(f"saved config has unknown option {sorted(unknown)[0]!r}")
        flat = {k: tuple(v) if isinstance(v, list) else v for k, v in flat.items()}
        return from_flat(cls, flat)

    def default_run_dir(self) -> Path:
        """``runs/<env>-<td3|rt>-g<gamma>[-h<hash>]-s<seed>`` (:func:`rt.deep.runs.run_name`,
        the sweep's scheme): the hash covers every other option that differs from its default
        (:func:`rt.deep.runs.options_tag`), the mode included."""
        named = ("env", "gamma", "tweak", "seed", *RUN_ONLY)
        default = flatten(TrainConfig())
        other = {k: v for k, v in flatten(self).items() if k not in named and v != default[k]}
        return Path("runs") / runs.run_name("rt" if self.tweak else "td3", self.gamma,
                                            self.seed, {"env": self.env},
                                            tag=runs.options_tag(other))

    def inactive_options(self) -> tuple[str, ...]:
        """Flat names of the options that cannot change this run: the ``tweak_*`` options
        when no r~ is learned here (no ``--tweak``; a ``--reward-from`` r~ is used with its
        own run's options). Resume and sweep checks do not compare them."""
        if self.tweak:
            return ()
        return tuple(leaf.flat for leaf in leaves(TrainConfig) if leaf.path[0] == "tweaker")

    def command(self, run_dir: Path | None = None, *, resume: bool = False) -> str:
        """The ``rt deep train`` command line of this config (defaults left out)."""
        import shlex

        argv = to_argv(self, skip=("run_dir", "resume", "overwrite"))
        if run_dir is not None:
            argv += ["--run-dir", str(run_dir)]
        if resume:
            argv.append("--resume")
        return shlex.join(["rt", "deep", "train", *argv])
