"""Campaigns (tiltquad.campaign, `tiltquad campaign`): the spec and its expansion, a grid on
the local engine (its table, its failures as rows, a run replayed by `tiltquad fly --config`),
an interrupted campaign resumed, and the same runs on a local Ray instance."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tiltquad.campaign import SpecError, load_spec, parse_spec, run_campaign, summary
from tiltquad.campaign.runner import execute
from tiltquad.cli import main
from tiltquad.config import RunConfig

#: Metrics and columns that time the computer, not the flight.
TIMING = ("wall_s", "flight_wall_s", "realtime_factor", "host")


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _finished(rows: Path) -> list[Path]:
    """The row files in ``rows`` (not the temporary files of rows being written)."""
    return [p for p in rows.glob("*.json") if not p.name.startswith(".")]


def _table(folder: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(folder / "results.parquet").to_pylist()


def test_smallest_spec_is_four_runs_with_the_fly_defaults(tmp_path):
    c = load_spec(_spec(tmp_path, '[campaign]\nduration = 2.0\ncontrollers = ["anc", "aftnc"]'
                                  "\nseeds = [0, 1]\n"))
    assert [(r.controller, r.seed) for r in c.runs] == [
        ("anc", 0), ("anc", 1), ("aftnc", 0), ("aftnc", 1)]
    assert all(r.replace(controller="aftnc", seed=0) == RunConfig(duration=2.0)
               for r in c.runs)
    assert c.group_by == ("controller",) and c.window == "0_2" and c.name == "spec"


def test_grid_and_random_draws(tmp_path):
    text = """
[campaign]
plant = "paper"
duration = 1.0
controllers = ["anc", "aftnc"]
uncertainty_scale = [0.0, 1.0]
xi0 = { min = [-0.1, -0.2, 0.0], max = [0.1, 0.2, 0.0] }
eta0 = { min = -0.05, max = 0.05 }
samples = 3
sample_seed = 11
gains = {"rot.nodes" = 64}
"""
    c = load_spec(_spec(tmp_path, text))
    assert len(c.runs) == 2 * 2 * 3
    assert c.group_by == ("controller", "uncertainty_scale")
    draws = [(r.xi0, r.eta0) for r in c.runs[:3]]
    for i, r in enumerate(c.runs):
        # The same draws (and seed = draw) for every grid combination: paired comparisons.
        assert (r.xi0, r.eta0) == draws[i % 3] and r.seed == i % 3
        assert -0.1 <= r.xi0[0] <= 0.1 and -0.2 <= r.xi0[1] <= 0.2 and r.xi0[2] == 0.0
        assert all(-0.05 <= e <= 0.05 for e in r.eta0)
        assert r.inertia_scale == r.rot_damping_scale == r.trans_damping_scale
        assert dict(r.gains) == {"rot.nodes": 64}
    assert len(set(draws)) == 3
    assert [c.labels[i]["uncertainty_scale"] for i in (0, 3, 6)] == [0.0, 1.0, 0.0]
    assert load_spec(_spec(tmp_path, text)).runs == c.runs  # seeded draws
    other = load_spec(_spec(tmp_path, text.replace("11", "12"), "b.toml"))
    assert [r.xi0 for r in other.runs] != [r.xi0 for r in c.runs]


@pytest.mark.parametrize("body, text", [
    ("seed = [0]", "campaign.seed: unknown key"),
    ("controllers = ['pid']", "campaign.controllers: 'pid': must be one of aftnc, anc"),
    ("duration = -2", "campaign.duration: -2: must be > 0"),
    ("xi0 = [0, 0]", "campaign.xi0: must be 3 numbers"),
    ("xi0 = { min = 0, max = 1 }", "campaign.xi0: a range {min, max} needs samples = N"),
    ("duration = { min = 1, max = 2 }\nsamples = 2", "campaign.duration: a range {min, max} is"),
    ("faults = [['fail-rotor 9at1']]", "campaign.faults: ['fail-rotor 9at1']: expected I@T"),
    ("gains = {'rot.k7' = 1}", "campaign.gains: {'rot.k7': 1}: unknown gain"),
    ("plant = 'paper'\nvariant = 'ideal'", "campaign.variant: needs the MuJoCo plant"),
    ("uncertainty_scale = 1\ninertia_scale = 1", "campaign.inertia_scale: give either"),
    ("samples = 0", "campaign.samples: must be an integer >= 1"),
    ("seeds = {count = 0}", "campaign.seeds: start must be an integer >= 0 and count >= 1"),
    ("windows = ['20-10']", "campaign.windows: the end must be after the start"),
])
def test_bad_specs_are_one_line_naming_the_key(body, text, tmp_path):
    with pytest.raises(SpecError) as info:
        load_spec(_spec(tmp_path, f"[campaign]\n{body}\n"))
    assert text in str(info.value) and "\n" not in str(info.value)
    assert str(info.value).startswith(str(tmp_path / "spec.toml"))
    with pytest.raises(SpecError, match="unknown table or key 'run'"):
        parse_spec({"campaign": {}, "run": {}})


def test_bad_spec_on_the_command_line_runs_nothing_and_loads_no_flight_library(tmp_path):
    spec = _spec(tmp_path, "[campaign]\ncontrollers = ['anc']\nsensor_noise = [0.1]\n")
    out = tmp_path / "out"
    code = ("import json, sys\nfrom tiltquad.cli import main\n"
            f"code = main(['campaign', {str(spec)!r}, '--out', {str(out)!r}])\n"
            "heavy = [m for m in ('numba', 'mujoco', 'rerun', 'matplotlib', 'pyarrow', 'ray')"
            " if m in sys.modules]\n"
            "print(json.dumps([code, heavy]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == [2, []]
    assert "campaign.sensor_noise: [0.1]: must be 2 or 4" in proc.stderr
    assert not out.exists()


GRID = """
[campaign]
name = "grid"
plant = "paper"
duration = 0.5
controllers = ["anc", "aftnc"]
# the last is 0.03 rad from theta = pi/2: the flight stops at once (singularity)
eta0 = [[0, 0, 0], [0.1, 0, 0], [0, 1.54, 0]]
gains = {"rot.nodes" = 64, "tra.nodes" = 64}
"""


def test_grid_campaign_on_the_local_engine(tmp_path, capsys):
    """Six runs on two processes: one row each with its status and config columns; a run
    replayed with `tiltquad fly --config` gives its row's metrics."""
    spec, out = _spec(tmp_path, GRID), tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    rows = _table(out)
    campaign = load_spec(spec)
    assert [r["id"] for r in rows] == [c.id for c in campaign.runs]
    assert [r["index"] for r in rows] == list(range(6))
    assert [(r["controller"], r["eta0_y"]) for r in rows] == [
        (c, e) for c in ("anc", "aftnc") for e in (0.0, 0.0, 1.54)]
    assert [r["status"] for r in rows] == ["completed", "completed", "singularity"] * 2
    assert all("singularity" in r["message"] for r in rows[2::3])
    assert {r["plant"] for r in rows} == {"paper"} and {r["duration"] for r in rows} == {0.5}
    assert all(r["gains"] == "rot.nodes=64; tra.nodes=64" for r in rows)
    assert all(r["rms_xi_0_2_x"] is None for r in rows)  # a 0.5 s flight has no 0-2 s window
    assert all(r["f2_err_rms_last5_x"] > 0 for r in rows[:2])
    assert all(r["wall_s"] > 0 and r["host"] for r in rows)
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 7 and csv[0].startswith('"id","index","status"')
    assert (out / "summary.png").stat().st_size > 0
    assert "ANC" in printed and "not completed" in printed and "singularity 1" in printed
    # Every run replays from its config file to the same metrics.
    row = rows[1]
    replay = tmp_path / "replay.json"
    assert main(["fly", "--config", str(out / "runs" / f"{row['id']}.json"),
                 "--metrics", str(replay)]) == 0
    m = json.loads(replay.read_text())
    assert m["f13_err_rms_last5"] == [row[f"f13_err_rms_last5_{a}"] for a in "xyz"]
    assert m["rms_eta_0_2"] is None and m["w_c_norm_end"] == row["w_c_norm_end"]
    assert m["config"] == json.loads((out / "runs" / f"{row['id']}.json").read_text())
    # A folder that holds a campaign is not run again without --resume.
    assert main(["campaign", str(spec), "--out", str(out)]) == 2
    assert "holds a campaign already" in capsys.readouterr().err
    assert main(["campaign", "--summary", str(out)]) == 0
    assert "6 of 6 runs done" in capsys.readouterr().out


def test_a_run_that_raises_is_a_row_with_its_message():
    text = RunConfig(plant="paper", duration=0.1, model="/no/such/vehicle.xml").to_json()
    result = execute(text)
    assert result["status"] == "error" and result["metrics"] is None
    assert result["message"].startswith("ValueError: model: no MJCF model file at")


def test_interrupted_campaign_resumes_and_flies_each_run_once(tmp_path):
    """Ctrl-C (SIGINT to this process) once the first row is written; the rows kept, the
    resumed campaign flies only the others."""
    spec = _spec(tmp_path, GRID.replace("duration = 0.5", "duration = 2.0").replace(
        ', [0, 1.54, 0]', ', [0, 0.1, 0]').replace(
        'controllers = ["anc", "aftnc"]', 'controllers = ["anc"]\nseeds = [0, 1]'))
    out = tmp_path / "out"
    campaign = load_spec(spec)
    rows = out / "rows"
    armed = [True]

    def on_sigint(signum, frame):
        if armed[0]:
            raise KeyboardInterrupt

    def press_ctrl_c():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and armed[0]:
            if rows.is_dir() and _finished(rows):
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.01)

    previous = signal.signal(signal.SIGINT, on_sigint)
    presser = threading.Thread(target=press_ctrl_c)
    try:
        presser.start()
        with pytest.raises(KeyboardInterrupt):
            run_campaign(campaign, out, jobs=2)
    finally:
        armed[0] = False
        presser.join()
        signal.signal(signal.SIGINT, previous)
    done = {p.stem: p.read_text() for p in _finished(rows)}
    assert 1 <= len(done) < 6
    assert len(_table(out)) == len(done)  # the table of the finished runs, written at the stop
    assert f"{len(done)} of 6 runs done" in summary(out)
    outcome = run_campaign(campaign, out, jobs=1, resume=True)
    assert (outcome.skipped, outcome.ran) == (len(done), 6 - len(done))
    table = _table(out)
    assert sorted(r["id"] for r in table) == sorted(c.id for c in campaign.runs)
    assert {r["status"] for r in table} == {"completed"}
    for run_id, text in done.items():  # not flown again
        assert (rows / f"{run_id}.json").read_text() == text


def test_ray_engine_gives_the_local_engine_metrics(tmp_path, monkeypatch):
    """Four runs as tasks on a local Ray instance (2 CPUs, started here: about 4 s to start,
    1.5 s to stop, 2 s for its workers to load the flight kernels) and on the local engine:
    the same computation on the same machine, so the same numbers."""
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    spec = _spec(tmp_path, GRID.replace(', [0, 1.54, 0]', '').replace(
        'controllers = ["anc", "aftnc"]', 'controllers = ["anc"]\nseeds = [0, 1]'))
    campaign = load_spec(spec)
    assert len(campaign.runs) == 4
    run_campaign(campaign, tmp_path / "local", jobs=1)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=80 * 2**20)
    try:
        outcome = run_campaign(campaign, tmp_path / "ray", engine="ray")
    finally:
        ray.shutdown()
    assert outcome.ran == 4 and outcome.statuses == {"completed": 4}
    local, remote = _table(tmp_path / "local"), _table(tmp_path / "ray")
    assert [r["id"] for r in remote] == [r["id"] for r in local]
    assert len({r["rms_xi_0_2_x"] for r in local}) == 1  # a 0.5 s flight: None
    assert len({r["f2_err_rms_last5_x"] for r in local}) == 4  # four different flights
    for a, b in zip(local, remote):
        assert {k: v for k, v in a.items() if k not in TIMING} == {
            k: v for k, v in b.items() if k not in TIMING}
