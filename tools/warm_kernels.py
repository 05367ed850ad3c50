"""Compile every numba kernel of the project once, in one process, before the tests.

The kernels are compiled with ``cache=True``: the first process to need one compiles it
(about a minute for all of them) and writes it to numba's cache beside its source; later
processes load it in a few seconds. The suite starts many fresh processes at once (its
two workers, the campaigns' Dask workers, the command line's), and on a fresh checkout
each would compile the kernels it meets itself. Run by ``make test``; with the cache
already written it takes a few seconds.
"""

import time

import numpy as np

from scanner.calibration.chessboard import Chessboard
from scanner.calibration.pattern_image import plane_hits
from scanner.cone_table import CameraRayTable, ConeTable
from scanner.files import default_sensor
from scanner.triangulation import Triangulator
from sims import grasp
from sims.grasp_scenario import load_grasp_scenario

started = time.perf_counter()
# the closed loop's kernels: the systems warm their own at construction
grasp.build(load_grasp_scenario(), 0)
# the triangulations' (calibration, prism, arm check)
sensor = default_sensor()
step = int(sensor.steps[len(sensor.steps) // 2])
tri = Triangulator(sensor, ConeTable.build(sensor, [step]), CameraRayTable.build(sensor))
uv = np.array([[sensor.camera.cx, sensor.camera.cy]])
steps = np.array([float(step)])
for method in (tri.exact_compiled, tri.cone, tri.plane):
    method(uv, steps)
# the calibration images'
ray = np.ones((1, 3))
Chessboard().shade(plane_hits(ray, ray, np.eye(3), np.ones(3))[1])
print(f"numba kernels ready in {time.perf_counter() - started:.0f} s")
