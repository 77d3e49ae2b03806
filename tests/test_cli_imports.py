"""The `tiltquad` command imports only what a command uses: the parser (help, usage errors)
needs no numba, MuJoCo, Rerun or matplotlib; a flight no Rerun or matplotlib unless it writes
a recording or figures; reading a recording no numba, MuJoCo or matplotlib; nothing imports
scipy.stats or scipy.spatial. Each case runs in a fresh interpreter and reads its sys.modules."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numba", "mujoco", "rerun", "matplotlib", "scipy.stats", "scipy.spatial")


def _run(argv: list[str]) -> dict:
    """Run ``main(argv)`` in a new interpreter; its exit code, output and heavy modules."""
    code = (
        "import json, sys\n"
        "from tiltquad.cli import main\n"
        "try:\n"
        f"    code = main({argv!r})\n"
        "except SystemExit as exc:\n"
        "    code = exc.code\n"
        f"loaded = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print(json.dumps({'code': code, 'loaded': loaded}), file=sys.stderr)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600)
    result = json.loads(proc.stderr.strip().splitlines()[-1])
    result["out"], result["err"] = proc.stdout, proc.stderr
    return result


def test_help_imports_no_heavy_library():
    r = _run(["--help"])
    assert r["code"] == 0 and "usage: tiltquad" in r["out"] and "fly" in r["out"]
    assert r["loaded"] == []
    r = _run(["fly", "--help"])
    assert r["code"] == 0 and "--gain GROUP.NAME=VALUE" in r["out"]
    assert r["loaded"] == []


@pytest.mark.parametrize("argv", [
    ["fly", "--duration", "-1"],
    ["fly", "--gain", "rot.k9=1"],
    ["compare", "--seed", "x"],
    ["allocate", "--force", "1", "2"],
    ["inspect"],
])
def test_usage_error_imports_no_heavy_library(argv):
    r = _run(argv)
    assert r["code"] == 2 and r["err"].startswith("tiltquad: error: ")
    assert r["loaded"] == []


@pytest.mark.parametrize("plant", ["mujoco", "paper"])
def test_flight_without_a_recording_imports_neither_rerun_nor_matplotlib(plant, tmp_path):
    metrics = tmp_path / "m.json"
    r = _run(["fly", "--plant", plant, "--duration", "0.05", "--metrics", str(metrics)])
    assert r["code"] == 0, r["err"]
    assert json.loads(metrics.read_text())["status"] == "completed"
    assert not {"rerun", "matplotlib", "scipy.stats", "scipy.spatial"} & set(r["loaded"]), \
        r["loaded"]


def test_recording_imports_rerun_and_reading_it_back_no_flight_library(tmp_path):
    rrd = tmp_path / "f.rrd"
    r = _run(["fly", "--plant", "paper", "--duration", "0.05", "--rrd", str(rrd)])
    assert r["code"] == 0, r["err"]
    assert "rerun" in r["loaded"]
    assert not {"matplotlib", "scipy.stats"} & set(r["loaded"]), r["loaded"]
    r = _run(["inspect", str(rrd)])
    assert r["code"] == 0 and "steps" in r["out"], r["err"]
    assert r["loaded"] == ["rerun"]


def test_the_command_line_names_match_the_package():
    """The names ``--help`` lists without importing MuJoCo are the package's own."""
    from tiltquad.cli import common
    from tiltquad.model import INTEGRATORS, VARIANTS
    from tiltquad.references import REFERENCES

    assert common.VARIANT_NAMES == VARIANTS
    assert common.INTEGRATOR_NAMES == INTEGRATORS
    assert set(common.REFERENCE_NAMES) == set(REFERENCES)
