"""Signals: SIGTERM handled like Ctrl-C, and writes a Ctrl-C must not cut in half.

- :func:`terminate_like_interrupt` (installed by the CLI, not by the API: a
  library does not take over a process's signals) makes SIGTERM raise
  :class:`Terminated`, a :class:`KeyboardInterrupt`, so a run stopped by
  ``kill`` or a scheduler's timeout keeps its partial results exactly as
  Ctrl-C does.
- :func:`deferred` holds SIGINT and SIGTERM back while a file is being
  written or renamed: a second Ctrl-C during the final flush waits the few
  milliseconds the flush takes instead of leaving half a file.
"""
from __future__ import annotations

import contextlib
import signal
import threading

_HELD = {signal.SIGINT, signal.SIGTERM}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would raise KeyboardInterrupt."""


def _raise_terminated(signum, frame):
    raise Terminated("terminated by SIGTERM")


def terminate_like_interrupt():
    """Make SIGTERM raise :class:`Terminated` (main thread only; elsewhere a no-op).

    Returns
    -------
    The previous handler, to restore with ``signal.signal(signal.SIGTERM, previous)``,
    or None when nothing was installed.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


@contextlib.contextmanager
def deferred():
    """Hold SIGINT and SIGTERM until the block ends (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


__all__ = ["Terminated", "terminate_like_interrupt", "deferred"]
