"""The controllers, the estimator and the paper plant contain no MuJoCo code, so the same
controller objects drive both plants."""

import json
import subprocess
import sys


def test_controllers_estimator_and_paper_plant_do_not_import_mujoco():
    code = (
        "import sys\n"
        "import tiltquad.control, tiltquad.estimation, tiltquad.plants, tiltquad.rbf\n"
        "import tiltquad.frames, tiltquad.references, tiltquad.uncertainty, tiltquad.sim\n"
        "import tiltquad.metrics\n"
        "bad = sorted(m for m in sys.modules if m == 'mujoco' or m.startswith('mujoco.'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


def test_the_same_controller_object_flies_both_plants():
    import numpy as np

    from tiltquad.control import make_controller
    from tiltquad.plants import MujocoPlant, PaperPlant
    from tiltquad.sim import simulate
    from tiltquad.uncertainty import Uncertainty

    mj = MujocoPlant(massless_tilt=True, uncertainty=Uncertainty.constant_inertia())
    paper = PaperPlant(mj.params, Uncertainty.constant_inertia())
    ctrl = make_controller("aftnc", mj.params)
    a = simulate(paper, ctrl, 0.5)
    b = simulate(mj, ctrl, 0.5, plant_name="mujoco")  # ideal-wrench mode, reset in between
    assert a.status == b.status == "completed"
    np.testing.assert_allclose(a.eta, b.eta, atol=1e-4)
    np.testing.assert_allclose(a.xi, b.xi, atol=1e-4)


def test_gains_and_controller_names_load_without_the_kernels():
    """tiltquad.control's gains and controller names (what the command's parser needs) load
    without numba, MuJoCo or SciPy; the controller classes still resolve from the package."""
    code = (
        "import json, sys\n"
        "from tiltquad.control import CONTROLLERS, RotationalGains\n"
        "loaded = sorted(m for m in ('numba', 'mujoco', 'scipy') if m in sys.modules)\n"
        "import tiltquad.control as c\n"
        "from tiltquad.control.aftnc import RotationalAFTNC\n"
        "from tiltquad.control.common import ControlOutput\n"
        "same = c.RotationalAFTNC is RotationalAFTNC and c.ControlOutput is ControlOutput\n"
        "public = all(hasattr(c, name) for name in c.__all__)\n"
        "print(json.dumps([loaded, same, public, CONTROLLERS, RotationalGains().nodes]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert json.loads(out.stdout) == [[], True, True, ["aftnc", "anc"], 512]
