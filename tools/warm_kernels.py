"""Compile every numba kernel of the project once, before the tests, in two processes.

The kernels are compiled with ``cache=True``: the first process to need one compiles it
(about a minute for all of them on one core) and writes it to numba's cache beside its
source; later processes load it in a few seconds. The suite starts many fresh processes at
once (its two workers, the campaigns' Dask workers, the command line's), and on a fresh
checkout each would compile the kernels it meets itself. Run by ``make test``: the
sensing's kernels (scanner, tracker, triangulations, calibration images) compile in a
second process while this one builds the closed loop (plant, navigation, control), whose
systems warm their own at construction. With the cache already written it takes a few
seconds.

``--part sensing``: only the sensing's kernels, in this process.
"""

import subprocess
import sys
import time

import numpy as np


def sensing() -> None:
    """The scanner's light paths, the tracker's, the triangulations' and the calibration
    images' kernels."""
    from perception.objects import ObjectTracker
    from scanner.calibration.chessboard import Chessboard
    from scanner.calibration.pattern_image import plane_hits
    from scanner.cone_table import CameraRayTable, ConeTable
    from scanner.files import default_sensor
    from scanner.system import sweep_core
    from scanner.triangulation import Triangulator

    sweep_core()
    ObjectTracker()
    sensor = default_sensor()
    step = int(sensor.steps[len(sensor.steps) // 2])
    tri = Triangulator(sensor, ConeTable.build(sensor, [step]), CameraRayTable.build(sensor))
    uv = np.array([[sensor.camera.cx, sensor.camera.cy]])
    steps = np.array([float(step)])
    for method in (tri.exact_compiled, tri.cone, tri.plane):
        method(uv, steps)
    ray = np.ones((1, 3))
    Chessboard().shade(plane_hits(ray, ray, np.eye(3), np.ones(3))[1])


def closed_loop() -> None:
    """The default grasp's diagram: every system's kernels, the sensing's from the cache
    once the other process has written them."""
    from sims import grasp
    from sims.grasp_scenario import load_grasp_scenario

    grasp.build(load_grasp_scenario(), 0)


if __name__ == "__main__":
    if sys.argv[1:] == ["--part", "sensing"]:
        sensing()
        sys.exit(0)
    started = time.perf_counter()
    other = subprocess.Popen([sys.executable, __file__, "--part", "sensing"])
    try:
        closed_loop()
    finally:
        rc = other.wait()
    if rc != 0:
        sys.exit(f"warm_kernels: the sensing's kernels failed to compile (exit {rc})")
    print(f"numba kernels ready in {time.perf_counter() - started:.0f} s")
