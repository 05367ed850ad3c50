"""tools/loop_profile.py: a py-spy profile's loop samples shared out by system callback,
on a made-up profile whose answer is known."""

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "loop_profile", Path(__file__).parents[1] / "tools" / "loop_profile.py"
)
loop_profile = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(loop_profile)


@pytest.fixture()
def profile(tmp_path):
    src = tmp_path / "run.py"
    src.write_text("def simulate(sim):\n    build()\n    sim.AdvanceTo(1.0)\n")
    run, loop = f"simulate ({src}:2)", f"simulate ({src}:3)"
    hydro = "Hydro._calc_forces (uvms/hydrodynamics.py:480)"
    twist = "Hydro._twists (uvms/hydrodynamics.py:450)"
    mpc = "Mpc._update (control/mpc.py:90)"
    lines = [
        f"<module> (x.py:1);{run};build (b.py:4) 40",  # building: not in the loop
        f"<module> (x.py:1);{loop} 30",  # Drake's own C++
        f"<module> (x.py:1);{loop};{hydro} 10",
        f"<module> (x.py:1);{loop};{hydro};{twist} 15",
        f"<module> (x.py:1);{loop};{mpc} 45",
    ]
    raw = tmp_path / "prof.raw"
    raw.write_text("\n".join(lines) + "\n")
    return raw


def test_each_callback_holds_its_share_of_the_loop_and_lines_their_own(profile):
    r = loop_profile.loop_profile(loop_profile.parse(profile))
    assert (r["samples"], r["loop_samples"]) == (140, 100)
    callbacks = dict(r["callbacks"])
    assert callbacks == pytest.approx(
        {
            "Mpc._update (control/mpc.py)": 0.45,
            loop_profile.DRAKE: 0.30,
            "Hydro._calc_forces (uvms/hydrodynamics.py)": 0.25,
        }
    )
    lines = dict(r["lines"])
    assert lines["Hydro._twists (uvms/hydrodynamics.py:450)"] == pytest.approx(0.15)
    assert lines["Hydro._calc_forces (uvms/hydrodynamics.py:480)"] == pytest.approx(0.10)


def test_a_profile_without_the_loop_says_so(tmp_path, capsys):
    raw = tmp_path / "prof.raw"
    raw.write_text("<module> (x.py:1);f (y.py:2) 5\n")
    assert loop_profile.main([str(raw)]) == 1
    assert "AdvanceTo" in capsys.readouterr().err
    assert loop_profile.main([str(tmp_path / "missing.raw")]) == 2
