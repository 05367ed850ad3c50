"""sims.stop_request: a Ctrl-C or SIGTERM during a run is a request noted at once and
acted on at the run's next boundary; a second one raises; the handlers in place before are
put back. (In processes of their own: a signal reaches a process's main thread, which a
test worker's test may not run in.)"""

import signal
import subprocess
import sys

_SCRIPT = """
import os, signal, sys
from sims.stop_request import StopRequest

sig = getattr(signal, sys.argv[1])
before = signal.getsignal(sig)
with StopRequest() as stop:
    print("before", stop.requested)
    os.kill(os.getpid(), sig)
    print("after one", stop.requested)
    try:
        os.kill(os.getpid(), sig)
        print("after two: not raised")
    except KeyboardInterrupt:
        print("after two: KeyboardInterrupt")
print("restored", signal.getsignal(sig) is before)
"""


def _run(name: str, ignore_sigint: bool = False) -> list[str]:
    disposition = signal.SIG_IGN if ignore_sigint else signal.SIG_DFL
    r = subprocess.run(
        [sys.executable, "-c", _SCRIPT, name],
        capture_output=True, text=True, timeout=60,
        preexec_fn=lambda: signal.signal(signal.SIGINT, disposition),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()


def test_the_first_signal_is_a_request_and_the_second_raises():
    for name in ("SIGINT", "SIGTERM"):
        assert _run(name) == [
            "before False", "after one True", "after two: KeyboardInterrupt", "restored True",
        ], name  # fmt: skip


def test_a_sigint_ignored_before_stays_ignored():
    """A shell's background job is born ignoring SIGINT: the run stays deaf to it."""
    assert _run("SIGINT", ignore_sigint=True) == [
        "before False", "after one False", "after two: not raised", "restored True",
    ]  # fmt: skip
