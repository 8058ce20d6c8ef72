"""The checksummed ``.pt`` files of a run folder (``checkpoint.pt``, ``checkpoint.prev.pt``,
``best_actor.pt``, ``last_actor.pt``; :mod:`rt.deep.runs` gives the layout): plain
``torch.save`` files of a dict that holds the sha256 of the rest of its content
(:data:`DIGEST`, :func:`content_digest`), written atomically by :func:`save_atomic`, checked by
:func:`load` (docs/reliability.md "File format"), and the record of the env a payload was
written for (:func:`env_record`, :func:`check_env_record`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rt.deep import atomic
from rt.deep.runs import CHECKPOINT, PREVIOUS, RunFolderError

if TYPE_CHECKING:
    import torch

#: Key of a ``.pt`` file's dict holding :func:`content_digest` of the rest of the dict.
DIGEST = "content_sha256"
#: First bytes of a ``.pt`` file of the first format (written until 2026-12-25; every
#: committed ``best_actor.pt`` / ``last_actor.pt`` of studies/results): a sha256 digest of
#: the rest of the file (32 bytes) follows, then the ``torch.save`` payload. :func:`load`
#: reads them; nothing writes them.
MAGIC = b"RTCKPT1\n"
#: Key of a ``.pt`` payload (checkpoint, best / last actor) holding :func:`env_record`.
ENV = "env"
#: The keys of :func:`env_record`.
ENV_KEYS = ("id", "mode", "obs_shape", "action_shape")


class CheckpointError(RunFolderError):
    """A checkpoint file is missing, damaged or not one of ours."""


def content_digest(obj: Any) -> str:
    """sha256 (hex) of a ``.pt`` payload's content: every key, value, tensor dtype, shape and
    byte, in order (dicts in insertion order, which ``torch.load`` keeps).

    A value is one of: dict (keys of the types below), list, tuple, str, bytes, bool, int,
    float (its exact ``float.hex``), None, ``torch.Tensor`` or ``np.ndarray``; anything else
    raises ``TypeError`` naming its type. Two payloads with the same digest load to equal
    content, whichever file bytes hold them.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _feed(h: Any, x: Any) -> None:
    import torch

    if isinstance(x, dict):
        h.update(b"d%d;" % len(x))
        for k, v in x.items():
            _feed(h, k)
            _feed(h, v)
    elif isinstance(x, (list, tuple)):
        h.update(b"%s%d;" % (b"l" if isinstance(x, list) else b"t", len(x)))
        for v in x:
            _feed(h, v)
    elif isinstance(x, torch.Tensor):
        t = x.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        h.update(f"N{a.dtype.str}{a.shape};".encode())
        h.update(a.reshape(-1).view(np.uint8))
    elif isinstance(x, str):
        b = x.encode("utf-8", "surrogatepass")
        h.update(b"s%d;" % len(b) + b)
    elif isinstance(x, bytes):
        h.update(b"b%d;" % len(x) + x)
    elif x is None or isinstance(x, bool):
        h.update(b"%r;" % x)
    elif isinstance(x, int):
        h.update(b"i%d;" % x)
    elif isinstance(x, float):
        h.update(b"f" + float(x).hex().encode() + b";")
    else:
        raise TypeError(f"a .pt payload cannot hold a {type(x).__name__} ({x!r:.80}): "
                        "only dicts, lists, tuples, str, bytes, numbers, None and tensors")


def save_atomic(obj: dict, path: Path, *, keep_previous: bool = False) -> Path:
    """``torch.save`` a dict with its :func:`content_digest`, written atomically to ``path``.

    The file is a plain ``torch.save`` file of ``{**obj, DIGEST: content_digest(obj)}``:
    ``torch.load(path, weights_only=True)`` opens it, and :func:`load` checks the digest.
    With ``keep_previous`` the file it replaces is kept as :data:`PREVIOUS` beside it (a hard
    link, so ``path`` exists at every moment).
    """
    import torch

    path = Path(path)
    if not isinstance(obj, dict):
        raise TypeError(f"save_atomic({path.name}): the payload must be a dict, not "
                        f"{type(obj).__name__}")
    if DIGEST in obj:
        raise ValueError(f"save_atomic({path.name}): the payload has a key {DIGEST!r} already "
                         "(pass the dict that checkpoints.load returned, without it)")
    buf = io.BytesIO()
    torch.save({**obj, DIGEST: content_digest(obj)}, buf)
    data = buf.getbuffer()
    prev = path.with_name(PREVIOUS)
    if keep_previous and path.exists() and not (prev.exists() and os.path.samefile(path, prev)):
        # (after a kill between these two steps both names are one file: nothing to keep)
        link = atomic.temporary_path(prev)
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        os.link(path, link)
        os.replace(link, prev)
        with contextlib.suppress(FileNotFoundError):  # rename onto the same file is a no-op
            link.unlink()
    return atomic.write_bytes_atomic(path, data, fsync=True)


def _way_out(path: Path) -> str:
    prev = path.with_name(PREVIOUS)
    if path.name == CHECKPOINT and prev.exists():
        return (f"the previous checkpoint is {prev}: `mv {prev} {path}` and --resume again "
                "(it is one checkpoint interval older), or start afresh with --overwrite")
    if path.name == CHECKPOINT:
        return "start the run afresh with --overwrite"
    return "delete it, or start the run afresh with --overwrite"


def load(path: Path) -> Any:
    """Load a file written by :func:`save_atomic`, checking its :func:`content_digest`.

    Returns the dict that was saved (without :data:`DIGEST`). Files of the first format
    (:data:`MAGIC` header and a sha256 of the file) load, checked by that sha256. A
    missing, empty, truncated, damaged or foreign file (a ``torch.save`` file without the
    digest included) raises :class:`CheckpointError` naming it and the way out.
    """
    import torch

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} does not exist") from None
    head = len(MAGIC) + 32
    damaged = (f"{path} is damaged: its content ({len(data)} bytes) does not match its "
               f"sha256 (truncated, or bytes changed on disk): {_way_out(path)}")
    if data.startswith(MAGIC):  # the first format: the digest of the file's bytes
        if len(data) < head:
            raise CheckpointError(f"{path} is truncated ({len(data)} bytes): {_way_out(path)}")
        digest, payload = data[len(MAGIC):head], memoryview(data)[head:]
        if hashlib.sha256(payload).digest() != digest:
            raise CheckpointError(damaged)
    elif data.startswith(b"PK\x03\x04"):  # a torch.save zip
        payload = memoryview(data)
    else:
        what = "empty" if not data else "not an rt checkpoint (unknown header)"
        raise CheckpointError(f"{path} is {what}: {_way_out(path)}")
    try:
        obj = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(f"{path} cannot be read ({type(e).__name__}: {first[:200]}): "
                              f"{_way_out(path)}") from None
    if data.startswith(MAGIC):
        return obj
    if not isinstance(obj, dict) or not isinstance(obj.get(DIGEST), str):
        raise CheckpointError(f"{path} holds no {DIGEST}: a torch file not written by rt, "
                              "one of a run folder from before checksums (`rt deep migrate "
                              f"{path.parent}` rewrites it), or damaged: {_way_out(path)}")
    digest = obj.pop(DIGEST)
    try:
        ok = content_digest(obj) == digest
    except TypeError:
        ok = False
    if not ok:
        raise CheckpointError(damaged)
    return obj


def arrays_to_tensors(d: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy arrays -> tensors (so checkpoints load with ``weights_only=True``)."""
    import torch

    return {k: torch.from_numpy(np.array(v)) for k, v in d.items()}


def tensors_to_arrays(d: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.numpy() for k, v in d.items()}


def env_record(env_id: str, mode: str, env: Any) -> dict[str, Any]:
    """What a ``.pt`` payload records of the env it was written for (key :data:`ENV`):
    ``{"id", "mode", "obs_shape", "action_shape"}``; the shapes are those of ``env``'s
    spaces as the networks see them (:func:`rt.deep.envs.make_env` of ``env_id`` and
    ``mode``: the remaining-time feature included in mode ``"finite"``), as lists."""
    return {"id": str(env_id), "mode": str(mode),
            "obs_shape": [int(n) for n in env.observation_space.shape],
            "action_shape": [int(n) for n in env.action_space.shape]}


def _env_text(rec: dict[str, Any]) -> str:
    return (f"env={rec['id']!r}, mode={rec['mode']!r}, observations "
            f"{tuple(rec['obs_shape'])}, actions {tuple(rec['action_shape'])}")


def check_env_record(payload: Any, path: Path, expected: dict[str, Any], source: Path) -> None:
    """Refuse a ``.pt`` payload written for another env than ``expected`` (the
    :func:`env_record` of the run's config, read from ``source``).

    A payload without the record (written before it existed) is not checked.

    Raises
    ------
    RunFolderError
        naming the file, both records and ``source``, where id, mode or a shape differs;
        or naming the key where the record is not one.
    """
    if not isinstance(payload, dict) or ENV not in payload:
        return
    rec = payload[ENV]
    ok = (isinstance(rec, dict) and set(ENV_KEYS) <= set(rec)
          and isinstance(rec["id"], str) and isinstance(rec["mode"], str)
          and all(isinstance(rec[k], (list, tuple))
                  and all(isinstance(n, int) and not isinstance(n, bool) for n in rec[k])
                  for k in ("obs_shape", "action_shape")))
    if not ok:
        shown = repr(rec)
        shown = shown if len(shown) <= 120 else shown[:117] + "..."
        raise CheckpointError(f"{path}: {ENV!r} is {shown}, expected an object with "
                              f"{', '.join(ENV_KEYS)} (str, str, list of int, list of int)")
    got = {"id": rec["id"], "mode": rec["mode"], "obs_shape": list(rec["obs_shape"]),
           "action_shape": list(rec["action_shape"])}
    want = {k: list(v) if isinstance(v, (list, tuple)) else v
            for k, v in expected.items() if k in ENV_KEYS}
    differ = [k for k in ENV_KEYS if got[k] != want[k]]
    if differ:
        raise RunFolderError(
            f"{path} was written for {_env_text(got)}, but {source} says {_env_text(want)} "
            f"({', '.join(differ)} differ): the config was edited, or the file belongs to "
            "another run; restore the config or use the run the file came from")
