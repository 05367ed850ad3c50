"""The default sensor's files in uvms/models/scanner/: its model and its cone table.

``python -m scanner.files`` rewrites both from :func:`scanner.sensor.default_scanner`
(the cone table takes about a minute: 2501 steps). A test checks that the committed model
is what the code says and that the committed table was fitted for it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from scanner.cone_table import ConeTable
from scanner.sensor import LaserScanner, default_scanner

FOLDER = Path(__file__).resolve().parent.parent / "uvms" / "models" / "scanner"
SENSOR_FILE = FOLDER / "palomer2018.yaml"
CONE_TABLE_FILE = FOLDER / "palomer2018_cones.npz"


def default_sensor() -> LaserScanner:
    """The default sensor, read from its committed file."""
    return LaserScanner.from_file(SENSOR_FILE)


def default_cone_table(scanner: LaserScanner | None = None) -> ConeTable:
    """The committed cone table, checked against ``scanner`` (default: the default sensor)."""
    return ConeTable.load(CONE_TABLE_FILE, scanner if scanner is not None else default_sensor())


def main() -> int:
    FOLDER.mkdir(parents=True, exist_ok=True)
    scanner = default_scanner()
    scanner.save(SENSOR_FILE)
    scanner = LaserScanner.from_file(SENSOR_FILE)  # the table is fitted for the file's model
    ConeTable.build(scanner, progress=True).save(CONE_TABLE_FILE)
    print(f"wrote {SENSOR_FILE} and {CONE_TABLE_FILE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
