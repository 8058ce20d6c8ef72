"""Use what a run learned: :func:`load_run` gives a run folder's config, policy, r~ and history.

* ``which="last"``: ``last_actor.pt`` of a finished run (the layout of ``best_actor.pt``,
  written at the end), else the networks of ``checkpoint.pt`` (``["td3"]["actor"]``,
  ``["tweaker"]``) of a run that stopped;
* ``which="best"``: ``best_actor.pt`` (``"actor"``, ``"tweaker"``: the r~ that was current
  when the best evaluation was taken).
* Folders of earlier versions of rt (flat ``config.json``, the two-critic agent's
  checkpoint, policy files without ``"tweaker"``, no ``last_actor.pt``) are rewritten into
  this layout by ``rt deep migrate`` (:mod:`rt.deep.commands.migrate`).
* r~ as used (issue 14): the loaded r~ has the run's ``tweak_bound`` inside it, and
  :meth:`LearnedRewardFn.used` applies the run's ``tweak_standardize`` / ``tweak_combine``
  / ``tweak_beta`` exactly as the critic target did (the standardization with the stored
  ``reward_affine`` of the last TD3 batch, or over a given batch).  A run with
  ``alive_bonus`` has no r~ (``reward=None``): its critic reward is ``r + c``.

Time convention (the one of training): in mode ``"finite"`` the networks see the env's
observation with the remaining time appended, computed by
:meth:`rt.deep.envs.RemainingTime.observation` itself with ``t`` = the number of steps taken
in the episode before the observation (0 at reset). In mode ``"infinite"`` ``t`` is ignored.
Observations given to :meth:`Policy.act` / :meth:`LearnedRewardFn.__call__` are the
base env's (``gym.make(env_id)``); ones that already carry the time feature (from
:func:`rt.deep.envs.make_env`) are used as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rt.deep import checkpoints, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.evaluate import ActionScale, check_env
from rt.deep.runs import RunFolderError

if TYPE_CHECKING:
    import torch

    from rt.deep.nets import Actor

__all__ = ["LearnedRewardFn", "Policy", "Run", "load_run", "policy_file", "with_time"]

WHICH = ("best", "last")


class _Clock:
    """What :meth:`RemainingTime.observation` reads of its wrapper: ``T`` and ``t``."""

    def __init__(self, T: int, t: int) -> None:
        self.T, self.t = int(T), int(t)


def with_time(obs: np.ndarray, t: int | np.ndarray, T: int | None) -> np.ndarray:
    """The network input of training: ``obs`` with ``(T - t) / T`` appended (``T`` not None).

    Parameters
    ----------
    obs : ``(d,)`` or ``(B, d)`` base-env observations.
    t : steps taken in the episode before ``obs`` (scalar, or ``(B,)`` for a batch).
    T : the time limit, or None (mode ``"infinite"``: ``obs`` is returned as float32).

    Returns
    -------
    ``(d + 1,)`` resp. ``(B, d + 1)`` float32 (``(d,)`` / ``(B, d)`` when ``T`` is None).
    """
    from rt.deep.envs import RemainingTime

    obs = np.asarray(obs, dtype=np.float32)
    if T is None:
        return obs
    if obs.ndim == 1:
        return RemainingTime.observation(_Clock(T, int(t)), obs)
    ts = np.broadcast_to(np.asarray(t), (obs.shape[0],))
    return np.stack([RemainingTime.observation(_Clock(T, int(ti)), o)
                     for o, ti in zip(obs, ts, strict=True)])


def _network_input(obs: np.ndarray, t, T: int | None, in_dim: int, what: str) -> np.ndarray:
    obs = np.asarray(obs, dtype=np.float32)
    if obs.ndim not in (1, 2):
        raise ValueError(f"{what}: obs of shape {obs.shape}, expected (d,) or (B, d)")
    d = obs.shape[-1]
    if d == in_dim:  # already the network's input (time feature included, or none needed)
        return obs
    if T is not None and d == in_dim - 1:
        if t is None:
            raise ValueError(f"{what}: a base-env observation needs its time step t (mode "
                             "'finite': the remaining time is part of the network's input)")
        return with_time(obs, t, T)
    expect = f"{in_dim - 1} (base env) or {in_dim} (with the time feature)" if T else f"{in_dim}"
    raise ValueError(f"{what}: observation of size {d}, expected {expect}")


#: ``"kind"`` of a file written by :meth:`Policy.save`.
POLICY_KIND = "rt.deep.load.Policy"


@dataclass
class Policy:
    """The deterministic actor of a run, in the env's action units.

    Attributes
    ----------
    actor : :class:`rt.deep.nets.Actor` (input ``obs_dim`` incl. the time feature).
    scale : :class:`rt.deep.evaluate.ActionScale` of the env's action space.
    T : time limit in mode ``"finite"``, else None.
    """

    actor: Actor
    scale: object
    T: int | None

    @property
    def obs_dim(self) -> int:
        return self.actor.obs_dim

    def act(self, obs: np.ndarray, t: int | None = None) -> np.ndarray:
        """``scale(pi(s_t))`` for one observation ``obs: (d,)`` at step ``t`` -> ``(k,)``
        float32 in the env's action units (bit for bit what training's evaluation does).

        ``t`` (steps since reset) is needed for a base-env observation in mode ``"finite"``;
        it is ignored for one that already carries the time feature, and in ``"infinite"``."""
        from rt.deep.nets import policy_action

        x = _network_input(obs, t, self.T, self.obs_dim, "Policy.act")
        if x.ndim != 1:
            raise ValueError(f"Policy.act: one observation at a time, got {x.shape}; "
                             "Policy.predict takes batches")
        return self.scale(policy_action(self.actor, x))

    def predict(self, observation: np.ndarray, state=None, episode_start=None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Stable-Baselines3's ``predict``: ``(actions, state)`` for ``observation: (d,)`` or
        a batch ``(B, d)`` -> ``(k,)`` or ``(B, k)`` float32, in the env's action units.

        The observation is the network's input: in mode ``"finite"`` the env must carry the
        remaining-time feature (``rt.deep.envs.make_env(id, "finite")``, as in training);
        for a base env's observation use :meth:`act` with the step ``t``. ``state`` and
        ``episode_start`` (recurrent policies in SB3) are passed through / ignored; the
        policy is deterministic (TD3's actor), so ``deterministic`` changes nothing, as for
        SB3's TD3. A batch row equals :meth:`act` of that row up to float rounding of the
        batched matrix product.
        """
        x = np.asarray(observation, dtype=np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim:
            hint = (f" (a base-env observation of size {self.obs_dim - 1}: wrap the env with "
                    "rt.deep.envs.make_env(id, 'finite'), or use Policy.act(obs, t))"
                    if self.T is not None and x.shape[-1:] == (self.obs_dim - 1,) else "")
            raise ValueError(f"Policy.predict: observation of shape {x.shape}, expected "
                             f"({self.obs_dim},) or (B, {self.obs_dim}){hint}")
        if x.ndim == 1:
            return self.act(x), state
        import torch

        with torch.inference_mode():
            a = self.actor(torch.from_numpy(np.ascontiguousarray(x))).numpy()
        return self.scale(a), state

    def save(self, path: str | Path) -> Path:
        """Write the policy to ``path`` (atomically): a plain torch file, so that
        ``torch.load(path, weights_only=True)`` opens it, of the actor's state dict
        (``"actor"``), its input and hidden widths, the action map (``"action_mid"``,
        ``"action_half"``: ``mid + half a``) and ``"T"`` (None in mode ``"infinite"``), with
        rt's content digest (:func:`rt.deep.checkpoints.save_atomic`). :meth:`load` reads it
        back, acting bit for bit as this policy. Returns the path."""
        import torch

        payload = {"kind": POLICY_KIND,
                   "actor": {k: v.detach().cpu().clone() for k, v in
                             self.actor.state_dict().items()},
                   "obs_dim": self.obs_dim, "hidden": list(self.actor.hidden),
                   "act_dim": self.actor.act_dim,
                   "action_mid": torch.from_numpy(np.array(self.scale.mid, np.float64)),
                   "action_half": torch.from_numpy(np.array(self.scale.half, np.float64)),
                   "T": self.T}
        return checkpoints.save_atomic(payload, Path(path))

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        """The policy :meth:`save` wrote to ``path`` (its digest checked);
        :class:`rt.deep.checkpoints.CheckpointError` naming the file if it is damaged or
        holds no policy (a run folder's ``best_actor.pt`` is read by :func:`load_run`)."""
        from rt.deep.nets import Actor

        path = Path(path)
        state = checkpoints.load(path)
        if not isinstance(state, dict) or state.get("kind") != POLICY_KIND:
            raise checkpoints.CheckpointError(
                f"{path} holds no policy written by Policy.save (kind "
                f"{state.get('kind') if isinstance(state, dict) else None!r}); a run "
                "folder's policy is loaded with rt.deep.load.load_run(folder)")
        actor = Actor(int(state["obs_dim"]), int(state["act_dim"]), tuple(state["hidden"]))
        _load_into(actor, state["actor"], path, "actor")
        scale = ActionScale(state["action_mid"].numpy(), state["action_half"].numpy())
        return cls(actor.requires_grad_(False).eval(), scale, state["T"])


@dataclass
class LearnedRewardFn:
    """The learned ``r~(s_t)`` of a run as a function of observation and time step.

    ``__call__(obs, t)``: ``obs: (d,)`` -> float, or ``(B, d)`` with ``t`` scalar or ``(B,)``
    -> ``(B,)`` float32; the same module call on the same float32 input as the critic target
    of training (``tweaker(batch.obs)``; a ``tweak_bound`` is inside the module, so it is
    applied). ``t`` as in :meth:`Policy.act`.

    :meth:`used` is the reward the critic got from it (:func:`rt.deep.tweaker.reward_as_used`
    with the run's ``combine``, ``beta``, ``standardize``).  Standardization needs a batch's
    statistics: ``used(..., affine="batch")`` standardizes over the given batch (exactly
    what the critic did on that batch); the default ``affine="stored"`` applies ``affine``,
    the map of the last TD3 batch before the loaded checkpoint (``reward_affine``), which is
    what a per-step wrapper can use.
    """

    tweaker: torch.nn.Module
    T: int | None
    combine: str = "replace"
    beta: float = 1.0
    standardize: bool = False
    affine: tuple[float, float] | None = None

    @property
    def obs_dim(self) -> int:
        return int(self.tweaker.obs_dim)

    def used(self, obs: np.ndarray, t: int | np.ndarray | None, reward,
             affine: str = "stored") -> float | np.ndarray:
        """The critic's reward on ``obs`` (as :meth:`__call__`) with true rewards ``reward``
        (float or ``(B,)``): float32 arithmetic, as in training.

        ``affine``: ``"stored"`` (the run's ``reward_affine``; ``ValueError`` if the run
        standardized but none is stored) or ``"batch"`` (the statistics of this batch).
        """
        import torch

        from rt.deep.tweaker import reward_as_used

        if affine not in ("stored", "batch"):
            raise ValueError(f"affine={affine!r}, expected 'stored' or 'batch'")
        if self.standardize and affine == "stored" and self.affine is None:
            raise ValueError("LearnedRewardFn.used: the run standardizes r~ (tweak_standardize) "
                             "but no reward_affine is stored; pass affine='batch'")
        x = _network_input(obs, t, self.T, self.obs_dim, "LearnedRewardFn.used")
        single = x.ndim == 1
        x = torch.from_numpy(np.ascontiguousarray(x.reshape(1, -1) if single else x))
        r = torch.as_tensor(np.asarray(reward, dtype=np.float32).reshape(-1))
        with torch.no_grad():
            out, _ = reward_as_used(self.tweaker(x), r, combine=self.combine, beta=self.beta,
                                    standardize=self.standardize,
                                    affine=self.affine if affine == "stored" else None)
        return float(out[0]) if single else out.numpy()

    def __call__(self, obs: np.ndarray, t: int | np.ndarray | None = None) -> float | np.ndarray:
        import torch

        x = _network_input(obs, t, self.T, self.obs_dim, "LearnedRewardFn")
        with torch.no_grad():
            if x.ndim == 1:
                return float(self.tweaker(torch.from_numpy(x.reshape(1, -1)))[0])
            return self.tweaker(torch.from_numpy(np.ascontiguousarray(x))).numpy()


@dataclass
class Run:
    """What :func:`load_run` returns.

    Attributes
    ----------
    config : the run's :class:`rt.deep.config.TrainConfig`.
    path : the run folder.
    which : ``"best"`` or ``"last"``.
    step : env step at which the loaded networks were saved.
    evals : rows of ``evals.csv`` (``[]`` if absent).
    final : ``final.json`` (None while the run has not finished).
    policy : the loaded :class:`Policy`.
    reward : the loaded :class:`LearnedRewardFn`, or None (see ``reward_note``). For a
        run paid a frozen r~ (``--reward-from``): that r~, stored with its policy, with
        the options of the run it came from (read from that run's ``config.json``).
    reward_note : why ``reward`` is None (``""`` when it is not).
    """

    config: object
    path: Path
    which: str
    step: int
    evals: list[dict[str, float]]
    final: dict | None
    policy: Policy
    reward: LearnedRewardFn | None
    reward_note: str = field(default="")


def _key(d: object, key: str, path: Path):
    if not isinstance(d, dict) or key not in d:
        raise RunFolderError(f"{path} has no key {key!r}: not a checkpoint of this run layout "
                             f"(one of an earlier rt: `rt deep migrate {path.parent}`)")
    return d[key]


def _load_into(module: torch.nn.Module, state: dict, path: Path, what: str) -> None:
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RunFolderError(f"{path}: the {what} weights do not fit the run's config "
                             f"({first[:200]})") from None


def saved_config(run_dir: Path):
    """The :class:`rt.deep.config.TrainConfig` of ``run_dir/config.json``;
    :class:`RunFolderError` naming the file for one that cannot be read."""
    try:
        return TrainConfig.from_saved(run_files.read_config(run_dir))
    except (TypeError, ValueError) as e:
        if isinstance(e, RunFolderError):
            raise
        raise RunFolderError(f"{run_dir / runs.CONFIG}: saved config cannot be read ({e})") \
            from None


def load_run(path: str | Path, which: str = "best") -> Run:
    """Load a run folder written by ``rt deep train``.

    Parameters
    ----------
    path : the run folder (holds ``config.json`` and ``best_actor.pt`` / ``checkpoint.pt``).
    which : ``"best"`` (``best_actor.pt``) or ``"last"`` (``last_actor.pt``, written when the
        run finished; else the training state ``checkpoint.pt`` of a run that stopped).

    Raises
    ------
    RunFolderError
        Naming the missing or damaged file, or the missing key; or naming the file and both
        values where the file was written for another env, mode or shapes than the run's
        ``config.json`` gives (:func:`rt.deep.checkpoints.check_env_record`; files written before
        they recorded their env are not checked).
    """
    from rt.deep.envs import make_env, time_limit
    from rt.deep.nets import Actor
    from rt.deep.tweaker import RewardTweaker

    if which not in WHICH:
        raise ValueError(f"which={which!r}, expected one of {WHICH}")
    run_dir = Path(path)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir} is not a folder: not a run folder")
    cfg = saved_config(run_dir)
    file = _policy_path(run_dir, which)
    state = checkpoints.load(file)
    if file.name in (runs.BEST, runs.LAST):
        actor_sd, tweaker_sd = _key(state, "actor", file), _key(state, "tweaker", file)
        step = int(state.get("step", -1))
    else:
        actor_sd = _key(_key(state, "td3", file), "actor", file)
        tweaker_sd, step = state.get("tweaker"), int(_key(state, "step", file))
    if cfg.tweak and tweaker_sd is None:
        raise RunFolderError(f"{file}: the run tweaked (tweak=True) but its 'tweaker' is None")
    use, note = _reward_options(cfg, tweaker_sd, file, run_dir)

    check_env(cfg.env)
    env = make_env(cfg.env, cfg.mode)
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape))
        T = time_limit(env) if cfg.mode == "finite" else None
        scale = ActionScale.from_space(env.action_space)
        expected = checkpoints.env_record(cfg.env, cfg.mode, env)
    finally:
        env.close()
    checkpoints.check_env_record(state, file, expected, run_dir / runs.CONFIG)
    actor = Actor(obs_dim, act_dim, cfg.td3.hidden)
    _load_into(actor, actor_sd, file, "actor")
    actor.requires_grad_(False).eval()
    reward = None
    if use is not None and tweaker_sd is not None:
        tweaker = RewardTweaker(obs_dim, use.hidden, bound=use.bound)
        _load_into(tweaker, tweaker_sd, file, "tweaker")
        affine = state.get("reward_affine")
        reward = LearnedRewardFn(tweaker.requires_grad_(False).eval(), T, combine=use.combine,
                                 beta=use.beta, standardize=use.standardize,
                                 affine=None if affine is None else tuple(affine))
    evals = run_files.read_evals(run_dir) if (run_dir / runs.EVALS).exists() else []
    final = run_files.read_final(run_dir / runs.FINAL) if (run_dir / runs.FINAL).exists() else None
    return Run(config=cfg, path=run_dir, which=which, step=step, evals=evals, final=final,
               policy=Policy(actor, scale, T), reward=reward, reward_note=note)


def _policy_path(run_dir: Path, which: str) -> Path:
    """The file :func:`load_run` reads: ``best_actor.pt``; or a finished run's
    ``last_actor.pt``, else the training checkpoint (a stopped run). ``RunFolderError``
    naming it where it does not exist."""
    if which == "best":
        file = run_dir / runs.BEST
    else:
        file = run_dir / runs.LAST
        if not file.exists():
            file = run_dir / runs.CHECKPOINT
    if not file.exists():
        raise RunFolderError(f"{file} does not exist: no {which!r} policy in {run_dir}"
                             + (" (try which='last')" if which == "best" else
                                f" (nor {runs.LAST})"))
    return file


def _reward_options(cfg: TrainConfig, tweaker_sd: dict | None, file: Path, run_dir: Path):
    """The tweaker options of the r~ in ``file`` (this run's, or for a run paid a frozen r~,
    ``--reward-from``, those of the run it came from: its bound is part of the network), and
    :attr:`Run.reward_note`; None for the options where no r~ is loaded."""
    if cfg.tweak:
        return cfg.tweaker, ""
    note = f"the run did not learn r~ (tweak=False in {run_dir / runs.CONFIG})"
    if not cfg.reward_from:
        return None, note
    use, why = ((None, f"{file} holds no r~ (no key 'tweaker')")
                if tweaker_sd is None else _source_options(cfg.reward_from))
    if why:
        return None, (f"{note}; it was paid the frozen r~ of reward_from={cfg.reward_from!r} "
                      f"({cfg.reward_from_which!r}), but {why}")
    return use, ""


def _source_options(source: str):
    """The tweaker options (:class:`rt.deep.config.TweakerConfig`) of the run a frozen r~
    came from, read from its ``config.json`` at ``source`` as the run recorded it (absolute,
    or relative to the working directory), and ``""``; or None and why they cannot be read."""
    src = Path(source)
    if not (src / runs.CONFIG).exists():
        return None, (f"{src / runs.CONFIG} is not found (the r~ is stored, its options "
                      "bound/combine/beta/standardize are in that file): run from the folder "
                      "the run was trained from")
    try:
        return TrainConfig.from_saved(run_files.read_config(src)).tweaker, ""
    except (TypeError, ValueError) as e:
        return None, f"{src / runs.CONFIG} cannot be read ({e})"


def policy_file(actor: dict, tweaker: dict | None, step: int, return_mean: float,
                reward_affine: tuple[float, float] | None, *, env: dict) -> dict:
    """The payload of ``best_actor.pt`` / ``last_actor.pt`` (written by
    :class:`rt.deep.train.Trainer` and ``rt deep migrate``, read by :func:`load_run`):
    actor and r~ state dicts, step, evaluation return, ``reward_affine`` and
    ``env`` (:func:`rt.deep.checkpoints.env_record`: the env the actor was trained on, checked
    against the run's config when loaded)."""
    return {"actor": actor, "tweaker": tweaker, "step": int(step),
            "return_mean": float(return_mean), "reward_affine": reward_affine,
            checkpoints.ENV: dict(env)}
