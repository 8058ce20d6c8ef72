"""``rt deep migrate RUN [RUN ...]``: rewrite run folders of earlier versions of rt in place
into the current layout, a one-off for folders that today's loaders no longer read.

What it converts (the loaders kept no branch for these; this module holds the converters):

* ``config.json``: the flat config of the runs before the nested :class:`TrainConfig`
  (``td3_impl``, which chose between two equal TD3 updates, dropped; ``compile``, which
  meant both, becomes ``td3_compile`` and ``tweak_compile``) -> the nested config; the
  rest of the file (versions, machine, ...) is kept;
* ``checkpoint.pt`` / ``checkpoint.prev.pt``: the two-critic agent's layout (``"agent"``,
  ``"agent_optim"``) -> ``"td3"`` (:meth:`rt.deep.td3.TD3Agent.get_state`'s); the fields of
  later versions get the values a resume used to give them (``tweak_rows`` 0,
  ``train_seconds`` NaN, ``recent_episodes`` none, the tweaker's streams freshly seeded
  from the run's seed (issue 14), ``reward_affine`` None, ``frozen_use`` the tweaker
  options of the ``reward_from`` run), and so does the ``best_state`` inside;
* ``best_actor.pt`` / ``last_actor.pt``: a file without ``"tweaker"`` of a run that learned
  no r~ gets ``"tweaker": None``;
* ``last_actor.pt`` of a finished run (``final.json``) that stopped before runs wrote it:
  written from its checkpoint (the last policy, its r~, step, the last evaluation's return,
  ``reward_affine``);
* a ``.pt`` file of the format before the digest (a plain ``torch.save`` file) is rewritten
  in the current one (:func:`rt.deep.checkpoints.save_atomic`); a rewritten file gets the env
  record of the run's config where it has none.

Every file is converted in memory first: a folder with one file that cannot be converted
(a tweaking run's policy without its r~, an option this rt does not know, a damaged file)
is refused with one line naming the file, and nothing of it is written. Each file is
replaced atomically; a file already in the current layout is left as it is (files of the
first ``.pt`` format, with the :data:`rt.deep.checkpoints.MAGIC` header, and files without an env
record load as they are), so a current folder is not changed. ``--dry-run`` prints what
would be rewritten.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rt.config import from_flat
from rt.deep import atomic, checkpoints, runs
from rt.deep.commands.report import expand_argv  # RUN ... -> --runs RUN ...
from rt.deep.config import _SECTIONS, TrainConfig

if TYPE_CHECKING:
    from torch import Tensor

__all__ = ["Config", "MigrationError", "expand_argv", "flat_config", "legacy_td3_state",
           "migrate", "run"]

#: The keys :meth:`rt.deep.train.Trainer.load_state_dict` reads of a checkpoint.
CHECKPOINT_KEYS = ("step", "n_updates", "episodes", "tweak_rows", "train_seconds",
                   "recent_episodes", "td3", "tweaker", "tweak_opt", "buffer", "rng",
                   "torch_rng", "gen", "tweak_rng", "tweak_gen", "reward_affine", "ep_seed",
                   "ep_actions", "evals", "best", "best_state", "last_td3", "last_rank",
                   "frozen_use")


@dataclass
class Config:
    runs: tuple[str, ...] = field(default=(), metadata={
        "help": "run folders to rewrite in place (may also be typed right after the command)"})
    dry_run: bool = field(default=False, metadata={
        "help": "print the files that would be rewritten; write nothing"})


class MigrationError(runs.RunFolderError):
    """A file that cannot be converted; the message names it."""


def run(cfg: Config) -> int:
    if not cfg.runs:
        raise ValueError("runs is empty: pass run folders, e.g. rt deep migrate runs/old-s0")
    for d in cfg.runs:
        done = migrate(d, dry_run=cfg.dry_run)
        verb = "would rewrite" if cfg.dry_run else "rewrote"
        print(f"{d}: {verb} {', '.join(p.name for p in done)}" if done else
              f"{d}: already current")
    return 0


def migrate(path: str | Path, *, dry_run: bool = False) -> list[Path]:
    """Rewrite the run folder ``path`` into the current layout (see the module docstring);
    returns the files rewritten (with ``dry_run``: that would be), ``[]`` for a current
    folder. :class:`MigrationError` naming the file for one that cannot be converted
    (nothing is written then)."""
    run_dir = Path(path)
    if not (run_dir / runs.CONFIG).is_file():
        raise MigrationError(f"{run_dir / runs.CONFIG} does not exist: not a run folder")
    payload = _read_json(run_dir / runs.CONFIG)
    cfg, nested = saved_config(payload, run_dir / runs.CONFIG)
    plan: dict[Path, Any] = {}  # file -> new content (dict: a .pt payload; str: text)
    if nested is not None:
        plan[run_dir / runs.CONFIG] = json.dumps({**payload, "config": nested}, indent=2,
                                                 default=str) + "\n"
    env = _EnvRecord(cfg)
    for name in (runs.BEST, runs.LAST):
        file = run_dir / name
        if file.exists():
            state, changed = _read_pt(file)
            if _convert_policy_file(state, cfg, str(file)) or changed:
                plan[file] = env.fill(state, file)
    checkpoint = None
    for name in (runs.CHECKPOINT, runs.PREVIOUS):
        file = run_dir / name
        if file.exists():
            state, changed = _read_pt(file)
            if _convert_checkpoint(state, cfg, file) or changed:
                plan[file] = env.fill(state, file)
            if name == runs.CHECKPOINT:
                checkpoint = state
    last = run_dir / runs.LAST
    if not last.exists() and (run_dir / runs.FINAL).exists() and checkpoint is not None:
        plan[last] = env.fill(_last_actor(checkpoint), last)
    if not dry_run:
        for file, content in sorted(plan.items(), key=lambda kv: kv[0] == run_dir / runs.CONFIG):
            if isinstance(content, str):
                atomic.write_text_atomic(file, content)
            else:
                checkpoints.save_atomic(content, file)
    return sorted(plan)


def saved_config(payload: Any, path: Path) -> tuple[TrainConfig, dict | None]:
    """The :class:`TrainConfig` of the ``config.json`` ``payload`` (file ``path``) and, for
    a flat config, the nested one to write instead (None for a nested one)."""
    saved = payload.get("config") if isinstance(payload, dict) else None
    try:
        if isinstance(saved, dict) and not any(name in saved for name in _SECTIONS):
            cfg = flat_config(saved)
            return cfg, json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
        return TrainConfig.from_saved(saved), None
    except (TypeError, ValueError) as e:
        raise MigrationError(f"{path}: saved config cannot be converted ({e})") from None


def flat_config(saved: dict) -> TrainConfig:
    """The config of a flat ``config.json`` of the runs before the nested configs:
    ``compile`` meant both ``td3_compile`` and ``tweak_compile``; ``td3_impl`` chose between
    two equal TD3 updates, now one. Options missing count as their default; an unknown one
    raises ``ValueError`` naming it."""
    flat = {k: v for k, v in saved.items() if k != "td3_impl"}
    if "compile" in flat:
        flat["td3_compile"] = flat["tweak_compile"] = flat.pop("compile")
    flat = {k: tuple(v) if isinstance(v, list) else v for k, v in flat.items()}
    return from_flat(TrainConfig, flat)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MigrationError(f"{path} cannot be read ({type(e).__name__}: {e})") from None


def _read_pt(path: Path) -> tuple[dict, bool]:
    """The payload of ``path`` and whether its format is one to rewrite (a plain
    ``torch.save`` file of the versions before the digest); files :func:`rt.deep.checkpoints.load`
    reads are read by it (checked)."""
    import torch

    data = path.read_bytes()
    old = False
    if data.startswith(b"PK\x03\x04"):
        try:
            obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
            raise MigrationError(f"{path} cannot be read ({type(e).__name__})") from None
        old = not (isinstance(obj, dict) and checkpoints.DIGEST in obj)
    if old:
        state = obj
    else:
        try:
            state = checkpoints.load(path)
        except runs.RunFolderError as e:
            raise MigrationError(str(e).splitlines()[0]) from None
    if not isinstance(state, dict):
        raise MigrationError(f"{path} holds {type(state).__name__}, not a dict of a run file")
    return state, old


def _convert_policy_file(state: dict, cfg: TrainConfig, path: str) -> bool:
    """``best_actor.pt`` / ``last_actor.pt`` (or a checkpoint's ``best_state``, ``path``
    naming it) in place; whether anything changed."""
    if "actor" not in state:
        raise MigrationError(f"{path} has no key 'actor': not a policy file of a run")
    if "tweaker" in state:
        return False
    if cfg.tweak:
        raise MigrationError(f"{path} has no key 'tweaker' (written before policy files held "
                             "r~): this tweaking run's r~ of that policy is unknown, cannot "
                             "convert")
    state["tweaker"] = None
    state.setdefault("reward_affine", None)
    return True


def _convert_checkpoint(state: dict, cfg: TrainConfig, path: Path) -> bool:
    """A ``checkpoint.pt`` payload in place; whether anything changed."""
    before = set(state)
    if "agent" in state or "agent_optim" in state:
        try:
            state["td3"] = legacy_td3_state(state)
        except ValueError as e:
            raise MigrationError(f"{path}: {e}") from None
        del state["agent"], state["agent_optim"]
    if "tweak_rng" not in state:  # before issue 14 one stream: the tweaker's freshly seeded
        import numpy as np
        import torch

        from rt.deep.train import tweak_seeds

        ss, pair_seed, _ = tweak_seeds(cfg.seed)
        state["tweak_rng"] = np.random.default_rng(ss).bit_generator.state
        state["tweak_gen"] = torch.Generator().manual_seed(pair_seed).get_state()
    if "frozen_use" not in state:
        state["frozen_use"] = _frozen_use(cfg, path)
    for key, value in (("tweak_rows", 0), ("train_seconds", math.nan),
                       ("recent_episodes", []), ("reward_affine", None)):
        state.setdefault(key, value)
    changed = set(state) != before
    if state.get("best_state") is not None:
        changed |= _convert_policy_file(state["best_state"], cfg, f"{path}['best_state']")
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise MigrationError(f"{path} has no key {missing[0]!r}: not a checkpoint this "
                             "migration knows")
    return changed


def _frozen_use(cfg: TrainConfig, path: Path) -> dict | None:
    """How the frozen r~ of a ``reward_from`` run is used (the source run's tweaker options,
    what the trainer stores as ``frozen_use``); None for any other run."""
    if not cfg.reward_from:
        return None
    source = Path(cfg.reward_from) / runs.CONFIG
    if not source.is_file():
        raise MigrationError(f"{path}: no 'frozen_use', and the run its r~ came from has no "
                             f"{source} (run from the folder the run was trained from)")
    src, _ = saved_config(_read_json(source), source)
    return dataclasses.asdict(src.tweaker)


def _last_actor(checkpoint: dict) -> dict:
    """The ``last_actor.pt`` payload of a finished run's (converted) checkpoint."""
    from rt.deep.load import policy_file

    evals = checkpoint["evals"]
    return policy_file(checkpoint["td3"]["actor"], checkpoint.get("tweaker"),
                       checkpoint["step"], evals[-1]["return_mean"] if evals else math.nan,
                       checkpoint.get("reward_affine"), env=checkpoint.get(checkpoints.ENV) or {})


class _EnvRecord:
    """The env record (:func:`rt.deep.checkpoints.env_record`) of a run's config, made once, and
    given to a rewritten file without one (its own is checked against it)."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg, self.record = cfg, None

    def fill(self, state: dict, path: Path) -> dict:
        from rt.deep.envs import make_env
        from rt.deep.evaluate import check_env

        if self.record is None:
            check_env(self.cfg.env)
            env = make_env(self.cfg.env, self.cfg.mode)
            try:
                self.record = checkpoints.env_record(self.cfg.env, self.cfg.mode, env)
            finally:
                env.close()
        if not state.get(checkpoints.ENV):
            state[checkpoints.ENV] = dict(self.record)
        try:
            checkpoints.check_env_record(state, path, self.record, path.parent / runs.CONFIG)
        except runs.RunFolderError as e:
            raise MigrationError(str(e)) from None
        return state


def legacy_td3_state(d: dict) -> dict:
    """The checkpoint layout of the earlier two-critic agent -> that of
    :meth:`rt.deep.td3.TD3Agent.get_state`.

    ``d["agent"]``: the ``nn.Module.state_dict()`` of the earlier agent (``actor.*``,
    ``actor_target.*``, ``critic.q1.<i>.weight`` (out, in) / ``.bias`` (out,), the same for
    ``critic.q2`` and ``critic_target``); ``d["agent_optim"]``: ``{"actor_opt",
    "critic_opt"}``, ``torch.optim.Adam`` state dicts whose parameter order is the actor's
    layers, resp. ``Q_1``'s layers then ``Q_2``'s (empty ``state`` before the first step).
    Raises ``ValueError`` naming a missing or mismatched key.
    """
    import torch

    for key in ("agent", "agent_optim"):
        if key not in d:
            raise ValueError(f"legacy agent checkpoint: missing key {key!r}")
    sd, optim = d["agent"], d["agent_optim"]

    def take(prefix: str) -> dict:
        out = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
        if not out:
            raise ValueError(f"legacy agent checkpoint: no keys 'agent.{prefix}*'")
        return out

    def layers(prefix: str) -> list[tuple[Tensor, Tensor]]:
        sub = take(prefix)
        idx = sorted({int(k.split(".")[0]) for k in sub})
        for i in idx:
            for p in ("weight", "bias"):
                if f"{i}.{p}" not in sub:
                    raise ValueError("legacy agent checkpoint: missing key "
                                     f"'agent.{prefix}{i}.{p}'")
        return [(sub[f"{i}.weight"], sub[f"{i}.bias"]) for i in idx]

    def stacked(prefix: str) -> dict:
        q1, q2 = layers(prefix + "q1."), layers(prefix + "q2.")
        if len(q1) != len(q2):
            raise ValueError(f"legacy agent checkpoint: {prefix}q1 and {prefix}q2 differ in depth")
        out = {}
        for i, ((w1, b1), (w2, b2)) in enumerate(zip(q1, q2, strict=True)):
            out[f"weights.{i}"] = torch.stack([w1, w2])
            out[f"biases.{i}"] = torch.stack([b1, b2])
        return out

    new: dict = {"actor": take("actor."), "actor_target": take("actor_target."),
                 "critic": stacked("critic."), "critic_target": stacked("critic_target.")}
    for name, net in (("actor_opt", "actor"), ("critic_opt", "critic")):
        if name not in optim:
            raise ValueError(f"legacy agent checkpoint: missing key 'agent_optim.{name}'")
        state = optim[name].get("state", {})
        if not state:  # before the first update: zero moments, step 0
            zeros = {k: torch.zeros_like(v) for k, v in new[net].items()}
            new[name] = {"step": 0, "exp_avg": zeros,
                         "exp_avg_sq": {k: z.clone() for k, z in zeros.items()}}
            continue
        n = 2 * len(layers("actor.net.")) if net == "actor" else 4 * len(layers("critic.q1."))
        if sorted(state) != list(range(n)):
            raise ValueError(f"legacy agent checkpoint: agent_optim.{name} has state for "
                             f"parameters {sorted(state)}, expected 0..{n - 1}")
        steps = {float(s["step"]) for s in state.values()}
        if len(steps) != 1:
            raise ValueError(f"legacy agent checkpoint: agent_optim.{name} step counts {steps}")
        moments = {}
        for key in ("exp_avg", "exp_avg_sq"):
            ts = [state[i][key] for i in range(n)]  # parameter order: (W, b) per layer
            if net == "actor":
                moments[key] = dict(zip(new["actor"], ts, strict=True))
            else:  # [Q_1 W, b, ..., Q_2 W, b, ...] -> stacked, named as the TwinCritic's
                h = n // 2
                moments[key] = {}
                for i in range(h // 2):
                    w1, b1, w2, b2 = ts[2 * i], ts[2 * i + 1], ts[h + 2 * i], ts[h + 2 * i + 1]
                    moments[key][f"weights.{i}"] = torch.stack([w1, w2])
                    moments[key][f"biases.{i}"] = torch.stack([b1, b2])
        new[name] = {"step": int(steps.pop()), **moments}
    return new
