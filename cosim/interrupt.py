"""Ctrl-C and SIGTERM: record the signal, so that no interrupted run is ever reported as a success.

The plant FMU's model is Python code that runs in the master's own interpreter (fmpy and
libcosimpy are Python hosts). A ``KeyboardInterrupt`` raised while that code runs is
caught by pythonfmu: the FMI call returns OK or an error status and the loop would go on,
or fail as an "FMU error"; raised in a logger callback, ctypes prints and drops it. The CLI
therefore installs :meth:`Interrupt.handlers`, which record the signal in :data:`INTERRUPT`
and raise ``KeyboardInterrupt``. Inside :meth:`Interrupt.polled` (the master's loop, which
looks at the record after every step) the first signal is only recorded, so no exception
ever reaches the FMU; inside :meth:`Interrupt.deferred` (a rename, a clean-up) none raises.
The publisher asks the record (:meth:`Interrupt.check`) before it renames anything, so an
interrupt that something swallowed still stops the run and nothing is published after it.

Exit status of an interrupted command: ``128 + signum``, i.e. 130 for SIGINT, 143 for SIGTERM.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _install(handler) -> dict:
    """``handler`` for each of :data:`SIGNALS` the process does not ignore (``trap '' INT``, a script's
    background job); the handlers it replaced."""
    return {s: signal.signal(s, handler) for s in SIGNALS if signal.getsignal(s) not in (signal.SIG_IGN, None)}


class Interrupt:
    """The first SIGINT/SIGTERM that reached this process while :meth:`handlers` were installed."""

    def __init__(self):
        self.signum: int | None = None
        self._deferred = 0
        self._polled = 0

    @property
    def pending(self) -> bool:
        return self.signum is not None

    @property
    def status(self) -> int:
        """The exit status of an interrupted command: 130 (SIGINT, or a bare ``KeyboardInterrupt``), 143 (SIGTERM)."""
        return 128 + (self.signum or signal.SIGINT)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum or signal.SIGINT).name

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a signal arrived, even one that was swallowed since."""
        if self.signum is not None:
            raise KeyboardInterrupt

    def _handle(self, signum, frame):
        first = self.signum is None
        if first:
            self.signum = signum
        if self._deferred or (first and self._polled):
            return
        raise KeyboardInterrupt

    @contextmanager
    def handlers(self):
        """Record SIGINT and SIGTERM (those not ignored) and raise ``KeyboardInterrupt`` on each; restore the old
        handlers after.

        Outside the main thread (where Python cannot set handlers) this does nothing.
        """
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        with self._installed():
            yield self

    @contextmanager
    def _installed(self):
        """Our handler on SIGINT and SIGTERM (those not ignored), a fresh record; the old handlers back after."""
        self.signum, self._deferred, self._polled = None, 0, 0
        previous = _install(self._handle)
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    @contextmanager
    def guarded(self):
        """:meth:`handlers` for the API's calls (:func:`cosim.run`): nothing if they are installed already.

        A signal the process ignores stays ignored. On the way out the old handlers come
        back, and a SIGTERM that arrived is sent again, after the call cleaned up: the
        process then ends (or the caller's own handler runs) as without this frame. A
        SIGINT that was only recorded raises ``KeyboardInterrupt``.
        """
        if threading.current_thread() is not threading.main_thread() or \
                any(signal.getsignal(s) == self._handle for s in SIGNALS):
            yield self
            return
        try:
            with self._installed():
                yield self
        finally:
            signum, self.signum = self.signum, None
            if signum == signal.SIGTERM:
                signal.raise_signal(signum)
        if signum is not None:
            raise KeyboardInterrupt

    def polled(self):
        """Inside, the first signal is only recorded, for code that polls :attr:`signum`; a second one raises."""
        return self._within("_polled")

    def deferred(self):
        """Inside, a signal is only recorded: what runs here (a rename, a clean-up) is not cut in two."""
        return self._within("_deferred")

    @contextmanager
    def _within(self, depth: str):
        setattr(self, depth, getattr(self, depth) + 1)
        try:
            yield self
        finally:
            setattr(self, depth, getattr(self, depth) - 1)

INTERRUPT = Interrupt()
