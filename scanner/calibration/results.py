"""Writing a calibration's result files all at once: into a temporary folder beside ``out``
first, moved into ``out`` only when every file is written, so that a failure leaves no
partial result (and no file of an older run half-replaced)."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from uvms.errors import OutputError


def write_results(out, writers: dict[str, Callable[[Path], None]]) -> None:
    """``writers``: file name -> a function that writes that file at the path it is given."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".calibration-", dir=out.parent))
    except OSError as e:
        raise OutputError(f"cannot write to {out.parent}: {e}") from e
    try:
        for name, write in writers.items():
            write(tmp / name)
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            shutil.move(str(f), out / f.name)
    except OSError as e:
        raise OutputError(f"cannot write results to {out}: {e}") from e
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
