"""`empc simulate`: metrics table, JSON and plot."""

import json
import subprocess
import sys

import pytest

from empc.cli import main


def test_simulate_default_writes_json_and_png(tmp_path, capsys):
    js, png = tmp_path / "m.json", tmp_path / "run.png"
    assert main(["simulate", "--json", str(js), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "final_torque_Nm" in out and "two_step_stiff" in out
    doc = json.loads(js.read_text())
    m = doc["metrics"]
    for key in ("final_torque_Nm", "peak_abs_psi_rad", "tto_s", "operator_energy_J", "min_torque_Nm"):
        assert key in m
    assert m["final_torque_Nm"] == pytest.approx(50.05, abs=0.15)
    assert m["peak_abs_psi_rad"] == pytest.approx(0.17, abs=0.005)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "run.png"]  # no temp files left


def test_scenario_list(capsys):
    assert main(["simulate", "--scenario", "list"]) == 0
    out = capsys.readouterr().out
    assert "two_step_stiff" in out and "brake_shutoff_pi" in out


def test_errors_are_reported_and_nothing_is_written(tmp_path, capsys):
    assert main(["simulate", "--scenario", "nope", "--json", str(tmp_path / "m.json")]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert main(["simulate", "--json", str(tmp_path / "missing" / "m.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('[plant]\nmodel="nutrunner"\n[plant.parameters]\nk_j=-5\n')
    assert main(["simulate", str(bad)]) == 2
    assert "plant.parameters.k_j: must be ≥ 0, got -5" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "empc.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("empc ")
