"""Stopping a command when asked: SIGTERM and Ctrl-C (SIGINT) end it within seconds.

Inside :func:`stop_on_signals` the first SIGTERM or SIGINT raises :class:`RunStopped` where the
program is, whatever it is doing (generating data, compiling, validating, training), so the
command's own clean-up runs: a fit writes its summary and keeps ``checkpoints/last.ckpt``.
A block that is about to finish anyway, such as one training step, can ask for the stop to wait
until it ends (:func:`hold`, :func:`release`): the signal then only marks the stop as pending, and the
stop is raised :data:`STEP_GRACE_S` seconds later at the latest. A further signal while
stopping says so and leaves the clean-up alone; one more ends the process at once.

``RunStopped`` derives from ``BaseException``, so ``except Exception`` blocks (a compile that
falls back to eager, a check that tolerates errors) let it through. The process exits with
``128 + signal number`` (:func:`exit_code`: 143 for SIGTERM, 130 for SIGINT), as a shell does.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from types import FrameType
from typing import Iterator

__all__ = [
    "STEP_GRACE_S", "RunStopped", "active", "exit_code", "hold", "pending", "raise_if_pending", "release", "signal_name",
    "stop_on_signals",
]

#: Longest wait, in seconds, for a deferred block (one training step) to end before stopping anyway.
STEP_GRACE_S = 2.0
#: The signals that stop a command.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class RunStopped(BaseException):
    """The command was asked to stop (``signum``: the signal that asked)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(f"stopped by {signal_name(self.signum)}")

    @property
    def exit_code(self) -> int:
        return exit_code(self.signum)


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for 15, …"""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_code(signum: int) -> int:
    """The exit status of a process stopped by ``signum``: ``128 + signum``, as a shell reports it."""
    return 128 + int(signum)


class _State:
    def __init__(self) -> None:
        self.depth = 0  # nesting of stop_on_signals
        self.previous: dict[int, object] = {}
        self.received: int | None = None
        self.stopping = False  # RunStopped was raised; the command is cleaning up
        self.notes = 0  # signals received while stopping
        self.deferring = 0


_STATE = _State()


def _note(message: str) -> None:
    """One line on stderr, written with ``os.write`` (safe inside a signal handler)."""
    with contextlib.suppress(OSError):
        os.write(2, f"\nlemurs: {message}\n".encode())


def _raise_stop() -> None:
    state = _STATE
    assert state.received is not None
    state.stopping = True
    _disarm()
    raise RunStopped(state.received)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    state = _STATE
    if state.stopping:
        state.notes += 1
        if state.notes == 1:
            _note(f"{signal_name(signum)}: already stopping, writing the run's record (a few seconds); send it again to quit now")
            return
        os._exit(exit_code(signum))
    if state.received is not None:  # a second signal while a step finishes: stop now
        _raise_stop()
    state.received = signum
    if state.deferring:
        _note(f"{signal_name(signum)} received: stopping after this step")
        _arm(STEP_GRACE_S)
        return
    _note(f"{signal_name(signum)} received: stopping")
    _raise_stop()


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    state = _STATE
    if state.received is not None and not state.stopping:
        _raise_stop()


def _arm(seconds: float) -> None:
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, seconds)


def _disarm() -> None:
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGTERM and SIGINT raise :class:`RunStopped` inside the block (re-entrant; the previous
    handlers come back when the outermost block ends). Outside the main thread, a no-op."""
    state = _STATE
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if state.depth == 0:
        state.previous = {signum: signal.signal(signum, _on_signal) for signum in STOP_SIGNALS}
        if hasattr(signal, "setitimer"):
            state.previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, _on_alarm)
        state.received, state.stopping, state.notes, state.deferring = None, False, 0, 0
    state.depth += 1
    try:
        yield
    finally:
        state.depth -= 1
        if state.depth == 0:
            _disarm()
            for signum, handler in state.previous.items():
                signal.signal(signum, handler)  # type: ignore[arg-type]
            state.previous = {}


def active() -> bool:
    """Whether the stop handlers are installed (inside :func:`stop_on_signals`)."""
    return _STATE.depth > 0


def pending() -> bool:
    """Whether a stop was asked for and not raised yet (a deferred block is finishing)."""
    return _STATE.received is not None and not _STATE.stopping


def raise_if_pending() -> None:
    """Raise the pending :class:`RunStopped`, if any."""
    if pending():
        _raise_stop()


def hold() -> None:
    """From now on a signal marks the stop as pending instead of raising it, and raises it
    :data:`STEP_GRACE_S` seconds later unless :func:`release` and :func:`raise_if_pending` come
    first: for a block about to end, such as one training step."""
    _STATE.deferring += 1


def release() -> bool:
    """End a :func:`hold`; whether a stop is pending (the caller keeps what it wants, e.g. a
    checkpoint of the step just finished, then calls :func:`raise_if_pending`)."""
    state = _STATE
    state.deferring = max(0, state.deferring - 1)
    return pending()
