"""Ctrl-C and SIGTERM during a closed-loop run: a request to stop at the run's next
period boundary, where the run ends as it would at its end (its summary, its log's
footer), rather than an exception raised wherever the main thread happens to be (inside a
system's callback, a log record, a solver).

A second signal raises KeyboardInterrupt at once: a run that is slow to reach its next
boundary still stops. A campaign stops its trials by its own means (``sims.campaign``).
"""

from __future__ import annotations

import signal
import threading


class StopRequest:
    """While active in the main thread, the first SIGINT or SIGTERM sets ``requested``;
    a second raises KeyboardInterrupt. Elsewhere (a campaign's worker thread, which no
    signal reaches) it installs nothing and is never requested. A SIGINT ignored when it
    is entered (a shell's background job) stays ignored."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self._previous: dict = {}

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                previous = signal.getsignal(sig)
                # a handler set from C (None) cannot be put back; an ignored one is kept
                if previous is None or previous == signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> bool:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}
        return False
