"""Signals: SIGTERM handled like Ctrl-C, and writes a Ctrl-C must not cut in half.

- :func:`terminate_like_interrupt` (installed by the CLI, not by the API: a
  library does not take over a process's signals) makes SIGTERM raise
  :class:`Terminated`, a :class:`KeyboardInterrupt`, so a run stopped by
  ``kill`` or a scheduler's timeout keeps its partial results exactly as
  Ctrl-C does.
- :func:`deferred` holds SIGINT and SIGTERM back while a file is being
  written or renamed, so a Ctrl-C never leaves half a row or half a file;
- :func:`ignored` drops them while a run that was already stopped keeps its
  results: a second Ctrl-C cannot cut that short.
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


class _Deferred:
    """See :func:`deferred`. Swaps in a handler that only records the signal (a signal that
    arrived just before the block but was not handled yet is recorded too: Python runs the
    handler in place when it gets round to it), then restores the handlers and delivers
    what was recorded as the old handlers would have."""

    depth = 0
    old: dict = {}
    pending: list = []

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        cls = _Deferred
        if cls.depth == 0:
            cls.pending = []
            cls.old = {}
            try:
                for s in _HELD:
                    cls.old[s] = signal.signal(s, _record)
            except BaseException:
                _restore(cls.old)
                raise
        cls.depth += 1
        return self

    def __exit__(self, *exc):
        if threading.current_thread() is not threading.main_thread():
            return False
        cls = _Deferred
        cls.depth -= 1
        if cls.depth == 0:
            old, pending = cls.old, cls.pending
            _restore(old)
            for signum in pending:
                _deliver(signum, old.get(signum))
        return False


def _record(signum, frame):
    _Deferred.pending.append(signum)


def _restore(old: dict) -> None:
    for s, handler in old.items():
        signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def _deliver(signum, handler) -> None:
    if callable(handler):
        handler(signum, None)
    elif handler in (signal.SIG_DFL, None):
        signal.raise_signal(signum)


def deferred():
    """Hold SIGINT and SIGTERM until the block ends (main thread only; elsewhere a no-op).

    A signal arriving inside is handled, as its handler would have handled it,
    only when the block is done, so a write and the count of what was written
    are never separated by a Ctrl-C.
    """
    return _Deferred()


@contextlib.contextmanager
def ignored():
    """Drop SIGINT and SIGTERM until the block ends (main thread only; elsewhere a no-op).

    For the few milliseconds a run spends keeping its results after a first
    Ctrl-C: further Ctrl-C presses there would only cut the rescue short.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in _HELD}
    try:
        yield
    finally:
        for s, handler in old.items():
            restore = handler if handler is not None else signal.SIG_DFL
            try:
                signal.signal(s, restore)
            except KeyboardInterrupt:
                # (a Ctrl-C landing the instant SIGINT's handler is back, while the rest are
                # restored: the run is already stopping for the first one; finish restoring)
                signal.signal(s, restore)


__all__ = ["Terminated", "terminate_like_interrupt", "deferred", "ignored"]
