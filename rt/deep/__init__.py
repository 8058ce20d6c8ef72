"""Deep reward tweaking: TD3 with a learned surrogate reward on MuJoCo (paper, Sec. 5.2).

Modules: :mod:`rt.deep.buffer` (episode replay buffer and segment sampling),
:mod:`rt.deep.tweaker` (reward network r~ and the ranking loss, eq. (loss)),
:mod:`rt.deep.envs`, :mod:`rt.deep.td3`, :mod:`rt.deep.train`, :mod:`rt.deep.runs`.

Importing this package sets no torch state (thread counts are the caller's business).
"""
