"""HiGHS (the LP solver behind cvxpy's ``cp.HIGHS``) without its banner on stdout.

Used by every LP of the tabular core (:mod:`rt.tabular.maxmargin`, :mod:`rt.tabular.modelbased`
and the independent LP of :mod:`rt.tabular.counterexample`), so that ``rt tabular ...``
prints only its results.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

__all__ = ["quiet_highs"]

_HIGHS_QUIET = False


def quiet_highs() -> None:
    """Keep HiGHS's banner off stdout (call before the first HiGHS solve; idempotent).

    highspy prints "Running HiGHS ... Copyright ..." on the first ``highspy.Highs()`` of a
    process, before cvxpy can pass ``output_flag`` / ``log_to_console`` (cvxpy PR #2714 fixed
    the order, but the banner moved to the constructor).  This constructs that first instance
    with file descriptor 1 pointed at ``os.devnull``; later instances print nothing, and
    cvxpy's ``verbose=False`` silences the solve log itself.
    """
    global _HIGHS_QUIET
    if _HIGHS_QUIET:
        return
    _HIGHS_QUIET = True
    try:
        import highspy
    except ImportError:  # pragma: no cover - highspy is a dependency
        return
    try:
        fd = sys.__stdout__.fileno() if sys.__stdout__ is not None else 1
    except (AttributeError, OSError, ValueError):
        fd = 1
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        highspy.Highs()
        with contextlib.suppress(OSError, AttributeError, TypeError):
            ctypes.CDLL(None).fflush(None)  # C stdio buffers go to devnull, not later to fd
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)
