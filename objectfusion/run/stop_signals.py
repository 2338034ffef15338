"""SIGINT / SIGTERM during a run: the first asks the run to stop after the frame in flight (it
then writes everything done so far); a second one exits at once with the signal's exit code.

Only the main thread can install signal handlers; a run started on another thread (a batch
worker, a test) keeps the handlers it has and is stopped by its caller.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Optional

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}
"""Shell convention: 128 + signal number."""


def exit_code_for(signal_name: str) -> int:
    """The exit code of a run stopped by the signal named ``signal_name`` ("SIGINT" -> 130)."""
    try:
        return EXIT_CODES.get(signal.Signals[signal_name], 1)
    except KeyError:
        return 1


class StopRequest:
    """Context manager: while active, SIGINT/SIGTERM set ``signal_name`` instead of raising."""

    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self._previous: dict[int, object] = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 1)

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            # Second signal: leave now. Files on disk are whole (every write is atomic).
            sys.stderr.write(f"\nobjectfusion: second {signal.Signals(signum).name}, exiting without saving\n")
            sys.stderr.flush()
            os._exit(EXIT_CODES.get(signum, 1))
        self.signum = signum
        sys.stderr.write(f"\nobjectfusion: {signal.Signals(signum).name}: stopping after this frame and saving "
                         "(send it again to exit at once)\n")
        sys.stderr.flush()

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            for s in EXIT_CODES:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()
