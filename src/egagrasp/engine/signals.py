"""A clean stop on Ctrl-C / SIGTERM: finish the step, save a checkpoint, then stop."""

from __future__ import annotations

import contextlib
import os
import signal
from typing import Any


class StopRequest:
    """SIGINT/SIGTERM set a flag checked between steps; a second signal aborts at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:
        if self.signum is not None:  # second signal: give up on the clean stop
            self.restore()
            raise KeyboardInterrupt
        self.signum = signum
        # the handler runs between any two bytecodes of the main thread: it must never raise
        # there (a print to the buffered sys.stderr raises when the signal lands inside another
        # write to it, e.g. tqdm's bar, and BrokenPipeError when stderr is gone), or the
        # exception would surface in whatever code was running — so write to fd 2 directly
        with contextlib.suppress(OSError):
            os.write(2, f"\n{signal.Signals(signum).name}: finishing this step, then saving a "
                        "checkpoint (press again to abort)\n".encode())

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: leave signals alone
                return

    def restore(self) -> None:
        for sig, prev in self._previous.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, prev)
        self._previous.clear()

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        """The signal's name (``SIGINT``), or ``stop`` when none arrived."""
        return signal.Signals(self.signum).name if self.signum else "stop"
