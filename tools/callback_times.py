"""How long each Python system callback takes per call while a run simulates: every
private method of the project's Drake systems (the ``LeafSystem`` subclasses defined in
its packages) timed with ``time.perf_counter``, then a ``uvms`` command run in this
process, then a table of calls, microseconds a call, seconds in all and the share of the
simulation loop (the time inside ``uvms.sim_config.advance_to``), largest first.

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python tools/callback_times.py -- \\
        sim grasp --perception truth --no-replay --no-plots --quiet --out DIR

A sampling profile (``tools/loop_profile.py``) says where the loop's time goes; this says
what one call of each callback costs inside the loop, which is several times what the same
call costs in a tight benchmark (cold caches between Drake's steps). Times are inclusive:
a callback's holds the other systems' outputs it evaluates, and a private helper it calls
is listed on its own row as well. The timers add about a microsecond a call.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import inspect
import pkgutil
import sys
import time
from pathlib import Path

PACKAGES = ("control", "perception", "planning", "scanner", "sims", "uvms")


def system_classes(modules) -> list[type]:
    """The LeafSystem subclasses defined in ``modules`` (modules or their names)."""
    from pydrake.systems.framework import LeafSystem

    found = []
    for m in modules:
        mod = importlib.import_module(m) if isinstance(m, str) else m
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if issubclass(cls, LeafSystem) and cls.__module__ == mod.__name__:
                found.append(cls)
    return found


def project_modules(root: Path | None = None) -> list[str]:
    """The modules of the project's packages that import (the others are skipped)."""
    root = root or Path(__file__).resolve().parents[1]
    names = []
    for pkg in PACKAGES:
        for info in pkgutil.walk_packages([str(root / pkg)], prefix=f"{pkg}."):
            try:
                importlib.import_module(info.name)
            except Exception:  # noqa: BLE001 - a module that needs what is not installed
                continue
            names.append(info.name)
    return names


def _timed(entry: list, f):
    """f, adding its calls and wall time (s) to entry = [calls, seconds]."""

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return f(*args, **kwargs)
        finally:
            entry[0] += 1
            entry[1] += time.perf_counter() - t0

    return wrapper


def instrument(classes) -> dict:
    """Wrap each private method (not dunder) of ``classes`` with a timer; returns the
    stats, {"Class.method": [calls, seconds]}, filled in as the methods run. Methods are
    wrapped on the class, so systems made afterwards declare the timed ones."""
    stats: dict = {}
    for cls in classes:
        for name, f in list(vars(cls).items()):
            if name.startswith("_") and not name.startswith("__") and inspect.isfunction(f):
                key = f"{cls.__name__}.{name}"
                setattr(cls, name, _timed(stats.setdefault(key, [0, 0.0]), f))
    return stats


def time_the_loop(modules, stats: dict) -> None:
    """Time ``uvms.sim_config.advance_to`` (the runs' one way of advancing the simulator)
    as ``stats["loop"]``, in every one of ``modules`` (names) that holds it."""
    import uvms.sim_config as sim_config

    original = sim_config.advance_to
    advance_to = _timed(stats.setdefault("loop", [0, 0.0]), original)
    for name in modules:
        mod = sys.modules.get(name)
        if mod is not None and getattr(mod, "advance_to", None) is original:
            mod.advance_to = advance_to


def table(stats: dict, wall_s: float, top: int = 25) -> list[str]:
    """The rows, largest total first: calls, us a call, s in all, share of ``wall_s``."""
    rows = sorted(((k, n, t) for k, (n, t) in stats.items() if n), key=lambda r: -r[2])
    return [
        f"{k:48s} {n:8d} calls {1e6 * t / n:9.1f} us/call {t:8.3f} s {100 * t / wall_s:5.1f} %"
        for k, n, t in rows[:top]
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--top", type=int, default=25, help="rows (default 25)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then a uvms command")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        print("give a uvms command after --, e.g. -- sim station-keep --out DIR", file=sys.stderr)
        return 2
    modules = project_modules()
    stats = instrument(system_classes(modules))
    loop: dict = {}
    time_the_loop(modules, loop)
    from sims.cli import main as uvms

    t0 = time.perf_counter()
    rc = uvms(command)
    wall = time.perf_counter() - t0
    n, in_loop = loop["loop"]
    base, what = (in_loop, "the simulation loop") if n else (wall, "the whole command")
    print(f"uvms {' '.join(command)}: exit {rc}, {wall:.2f} s, {in_loop:.2f} s in the loop "
          f"(shares are of {what})")  # fmt: skip
    for row in table(stats, base, args.top):
        print(row)
    return rc


if __name__ == "__main__":
    sys.exit(main())
