"""Deep reward tweaking: TD3 with a learned surrogate reward on MuJoCo (paper, Sec. 5.2).

Modules: :mod:`rt.deep.buffer` (episode replay buffer and segment sampling),
:mod:`rt.deep.tweaker` (reward network r~ and the ranking loss, eq. (loss)),
:mod:`rt.deep.envs`, :mod:`rt.deep.td3`, :mod:`rt.deep.train`, :mod:`rt.deep.runs` (run
folders: layout, names, lock; their files: :mod:`rt.deep.atomic`,
:mod:`rt.deep.checkpoints`, :mod:`rt.deep.run_files`), :mod:`rt.deep.load` (:func:`load_run`:
a run's policy, r~ and history) and :mod:`rt.deep.wrappers` (``LearnedReward``).

Importing this package sets no torch state (thread counts are the caller's business) and
imports nothing heavy: ``rt.deep.load_run`` is imported when first used.
"""

from __future__ import annotations

__all__ = ["load_run"]


def __getattr__(name: str):
    if name == "load_run":
        from rt.deep.load import load_run

        return load_run
    raise AttributeError(f"module 'rt.deep' has no attribute {name!r}")
