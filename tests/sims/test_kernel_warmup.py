"""Every numba kernel a grasp's loop calls is compiled when its system is made: none gains
a signature while the simulation runs (a compile there costs a timed run up to seconds)."""

import gc

import pytest
from numba.core.registry import CPUDispatcher

from sims import grasp
from sims.catalog import SIMS


def _signatures() -> dict:
    return {
        id(o): (f"{o.py_func.__module__}.{o.__name__}", len(o.signatures))
        for o in gc.get_objects()
        if isinstance(o, CPUDispatcher)
    }


@pytest.mark.parametrize("perception", ["Truth", "Scanner"])
def test_no_kernel_compiles_in_the_loop(perception):
    sc = SIMS["grasp"].load(
        None, [f"perception=!{perception}Perception {{}}", "replay=false", "mission.max_time_s=4"]
    )
    g = grasp.build(sc, 0)
    before = _signatures()
    grasp.simulate(g, sc)
    new = [
        f"{name}: {before.get(k, (name, 0))[1]} -> {n}"
        for k, (name, n) in _signatures().items()
        if before.get(k, (name, 0))[1] != n
    ]
    assert not new, "compiled in the loop: " + "; ".join(new)
