"""Where a closed-loop run's simulation loop spends its time, by Drake system, from a
py-spy profile: the share of the samples taken inside ``AdvanceTo`` that each Python
system callback holds (the first frame below the loop), the rest being Drake's own C++
(the plant's step, its contact solver, the framework), and the lines that hold the most
samples themselves.

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/py-spy record -r 200 -f raw -o prof.raw -- \\
        .venv/bin/uvms sim grasp --no-replay --out DIR
    .venv/bin/python tools/loop_profile.py prof.raw [--top 15]

The loop is found as the deepest frame whose source line calls ``AdvanceTo(``; samples
outside it (imports, building, plots) are left out. Shares are of the loop's samples; a
callback's share holds what Drake computes for the ports it evaluates (the plant's
kinematics for its body poses, another system's output).
"""

from __future__ import annotations

import argparse
import collections
import linecache
import re
import sys
from pathlib import Path

_FRAME = re.compile(r"^(?P<func>.*) \((?P<file>[^()]*):(?P<line>\d+)\)$")
DRAKE = "Drake (C++: the plant's step, contact, framework)"


def parse(path: Path) -> list[tuple[list[str], int]]:
    """py-spy's raw (collapsed) stacks: (frames outermost first, sample count)."""
    stacks = []
    for text in path.read_text().splitlines():
        if not text.strip():
            continue
        frames, _, count = text.rpartition(" ")
        stacks.append((frames.split(";"), int(count)))
    return stacks


def _calls_advance_to(frame: str) -> bool:
    m = _FRAME.match(frame)
    return bool(m) and "AdvanceTo(" in linecache.getline(m["file"], int(m["line"]))


def _short(frame: str, keep_line: bool) -> str:
    m = _FRAME.match(frame)
    if not m:
        return frame
    where = m["file"]
    for root in (str(Path.cwd()) + "/", "site-packages/"):
        where = where.split(root)[-1]
    return f"{m['func']} ({where}:{m['line']})" if keep_line else f"{m['func']} ({where})"


def loop_profile(stacks, top: int = 15) -> dict:
    """The loop's sample count, its share per system callback and per line (self)."""
    loop_samples = 0
    by_callback, by_line = collections.Counter(), collections.Counter()
    for frames, n in stacks:
        inside = [i for i, f in enumerate(frames) if _calls_advance_to(f)]
        if not inside:
            continue
        below = frames[inside[-1] + 1 :]
        loop_samples += n
        by_callback[_short(below[0], keep_line=False) if below else DRAKE] += n
        by_line[_short(below[-1], keep_line=True) if below else DRAKE] += n
    share = lambda c: [(k, n / loop_samples) for k, n in c.most_common(top)]  # noqa: E731
    return {
        "loop_samples": loop_samples,
        "samples": sum(n for _, n in stacks),
        "callbacks": share(by_callback) if loop_samples else [],
        "lines": share(by_line) if loop_samples else [],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("raw", type=Path, help="py-spy record -f raw output")
    ap.add_argument("--top", type=int, default=15, help="rows per table")
    args = ap.parse_args(argv)
    if not args.raw.is_file():
        print(f"no such file: {args.raw}", file=sys.stderr)
        return 2
    r = loop_profile(parse(args.raw), args.top)
    if not r["loop_samples"]:
        print(
            "no sample inside a line that calls AdvanceTo( (run from the project's checkout, "
            "with py-spy's default Python-only stacks)",
            file=sys.stderr,
        )
        return 1
    print(f"{r['loop_samples']} of {r['samples']} samples in the simulation loop")
    print("by system callback (share of the loop):")
    for k, s in r["callbacks"]:
        print(f"  {100 * s:5.1f} %  {k}")
    print("by line, its own time:")
    for k, s in r["lines"]:
        print(f"  {100 * s:5.1f} %  {k}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
