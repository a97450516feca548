"""``empc capability``: the VDI/VDE 2645-2 statistics, the joint classes, a real run of the
compiled C in the hybrid plant, the report table and the CLI's errors."""

import json
import math

import numpy as np
import pytest

from empc.cli import main
from empc.config import load_config
from empc.models.nutrunner import capability as cap
from empc.models.nutrunner.report import capability_table, check_capability_doc


# ------------------------------------------------------------------ statistics

def test_capability_indices_hand_computed():
    # μ = 50.05, s = sqrt(0.05/3) = 0.1290994, LSL/USL = 49/51 (±2 % of 50)
    # Cm = 2 / (6 s) = 2.5819889, Cmk = min(0.95, 1.05) / (3 s) = 2.4528895
    st = cap.capability_indices([49.9, 50.0, 50.1, 50.2], 50.0, 2.0)
    assert st.mean == pytest.approx(50.05, abs=1e-12)
    assert st.std == pytest.approx(0.1290994, abs=1e-7)
    assert (st.LSL, st.USL) == pytest.approx((49.0, 51.0), abs=1e-12)
    assert st.Cm == pytest.approx(2.5819889, abs=1e-6)
    assert st.Cmk == pytest.approx(2.4528895, abs=1e-6)


def test_capability_indices_off_centre_and_outside():
    # a mean below the LSL gives a negative Cmk: (μ − LSL)/3s = (24 − 24.5)/(3·1) with s = 1
    st = cap.capability_indices([23.0, 24.0, 25.0], 25.0, 2.0)
    assert st.std == pytest.approx(1.0, abs=1e-12)
    assert st.Cm == pytest.approx(1.0 / 6.0, abs=1e-12)
    assert st.Cmk == pytest.approx((24.0 - 24.5) / 3.0, abs=1e-12)


@pytest.mark.parametrize("values, match", [([50.0], "at least 2"), ([50.0, 50.0], "zero spread"),
                                           ([50.0, math.nan], "non-finite")])
def test_capability_indices_refuses_what_it_cannot_certify(values, match):
    with pytest.raises(ValueError, match=match):
        cap.capability_indices(values, 50.0)


def test_joint_classes_match_their_definitions():
    cl = {c.name: c for c in cap.joint_classes()}
    assert list(cl) == ["hard", "medium", "soft"]
    assert cl["hard"].k_j == pytest.approx(85.944, abs=1e-3)      # 0.9·50 / (π/6)
    assert cl["soft"].k_j == pytest.approx(7.958, abs=1e-3)       # 0.9·50 / (324°)
    assert cl["medium"].k_j == 60.0
    # 10 % → 100 % of 50 Nm: the rotation is the class angle
    assert math.degrees(0.9 * 50.0 / cl["hard"].k_j) == pytest.approx(30.0, abs=1e-9)
    assert math.degrees(0.9 * 50.0 / cl["soft"].k_j) == pytest.approx(324.0, abs=1e-9)
    assert load_config().plant_model.joint_classes() == cap.joint_classes()


def test_config_for_target_overrides_the_reference_and_the_shutoff_bound():
    cfg = load_config()
    assert cap.config_for_target(cfg, 50.0) is cfg
    c25 = cap.config_for_target(cfg, 25.0)
    assert c25.params.value("T_target") == 25.0
    assert c25.params.value("k_j") == cfg.params.value("k_j")
    ph = {p.name: p for p in c25.controller.phases}
    assert ph["tightening"].references == (25.0,)
    with pytest.raises(ValueError, match=r"--targets: 60 Nm: .*references\.r.*60"):
        cap.config_for_target(cfg, 60.0)     # outside the Tightening reference box [10, 55]


# ------------------------------------------------------------------ a real run of the compiled C

def test_medium_class_at_50_Nm_on_the_compiled_c():
    cfg = load_config()
    lines = []
    res = cap.run_capability(cfg, targets=(50.0,), runs=3, seed=0, classes=("medium",), progress=lines.append)
    (c,) = res.classes
    assert (c.name, c.target_Nm, len(c.runs)) == ("medium", 50.0, 3)
    # the stiffness draws are the documented stream: uniform in ±10 % of 60 Nm/rad
    rng = cap._rng(0, "medium", 50.0)
    assert [r.k_j for r in c.runs] == pytest.approx(rng.uniform(54.0, 66.0, size=3).tolist(), rel=0, abs=0)
    for r in c.runs:
        assert 54.0 <= r.k_j <= 66.0
    # the nominal controller on the medium joint: within ±2 % of 50 Nm, no loosening, |ψ| ≤ 0.1 rad
    assert abs(c.stats.mean - 50.0) <= 1.0
    assert all(abs(r.torque_Nm - 50.0) <= 1.0 for r in c.runs)
    assert not any(r.loosened for r in c.runs)
    assert all(r.min_torque_Nm > r.loosening_bound_Nm for r in c.runs)
    assert max(r.peak_abs_psi_rad for r in c.runs) <= 0.1
    assert all(math.isfinite(r.joint_stop_s) and 0.07 < r.joint_stop_s < 0.1 for r in c.runs)
    # a released run has its current at 0 and a release after the stop
    for r in c.runs:
        if r.released:
            assert 0.0 <= r.release_s <= res.t_final - r.joint_stop_s - cap.RELEASE_HOLD_S
            assert abs(r.i_final_A) <= 1.0
    # the end estimate is the end phase's state vector, by name
    for r in c.runs:
        names = dict(r.xhat_final)
        assert set(names) == set({p.name: p for p in cfg.controller.phases}[r.final_phase].state_names)
        assert all(math.isfinite(v) for v in names.values())
    assert c.stats.std == pytest.approx(float(np.std([r.torque_Nm for r in c.runs], ddof=1)), rel=1e-12)
    doc = res.to_json()
    js = doc["classes"][0]
    assert js["loosened"] == 0 and js["released"] == sum(r.released for r in c.runs)
    assert (js["release_s_max"] is None) == (js["released"] < 3)
    assert doc["mean_shift_Nm"] == 0.0            # one class: no difference of class means
    json.dumps(doc, allow_nan=False)               # strict JSON
    assert "| medium | 50 | 54.0–66.0 | 3 |" in capability_table(doc)
    assert len(lines) == 4 and lines[0].startswith("target 50 Nm")


# ------------------------------------------------------------------ report table and the CLI

def _doc(**over):
    c = {"name": "hard", "target_Nm": 25.0, "k_j_min": 77.3, "k_j_max": 94.5, "runs": 3, "mean_Nm": 25.01,
         "std_Nm": 0.02, "Cm": 8.3, "Cmk": 8.2, "tolerance_pct": 2.0, "loosened": 0, "released": 3,
         "release_s_max": 0.21, "peak_abs_psi_rad_max": 0.05}
    c.update(over)
    return {"classes": [c], "mean_shift_Nm": 0.0}


def test_capability_table_rows():
    t = capability_table(_doc())
    assert "| hard | 25 | 77.3–94.5 | 3 | 25.010 | 0.020 | 8.30 | 8.20 | 0/3 | 3/3 | 210 | 0.050 |" in t
    assert "| — |" in capability_table(_doc(release_s_max=None, released=2))
    d = _doc()
    del d["classes"][0]["Cmk"]
    with pytest.raises(ValueError, match=r"classes\[0\]\.Cmk: missing"):
        check_capability_doc(d)


@pytest.mark.parametrize("argv, message", [
    (["--targets", "25,abc"], "--targets: 'abc' is not a number"),
    (["--targets", "-5"], "--targets: each target must be a positive"),
    (["--targets", "25,25"], "--targets: a target is repeated"),
    (["--runs", "1"], "--runs: must be ≥ 2 (Cm needs a spread), got 1"),
    (["--targets", "60"], "--targets: 60 Nm: "),
    (["--seed", "-1"], "--seed: must be an integer ≥ 0, got -1"),
])
def test_cli_errors_name_the_field_and_the_value(tmp_path, capsys, argv, message):
    out = tmp_path / "cap.json"
    assert main(["capability", "--json", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_refuses_a_missing_output_folder_before_running(tmp_path, capsys):
    out = tmp_path / "no_such_dir" / "cap.json"
    assert main(["capability", "--json", str(out)]) == 2
    assert f"--json: output folder {str(out.parent)!r} does not exist" in capsys.readouterr().err


def test_report_refuses_a_bad_capability_json_before_the_campaign(tmp_path, capsys):
    bad = tmp_path / "cap.json"
    d = _doc()
    del d["classes"][0]["released"]
    bad.write_text(json.dumps(d))
    assert main(["report", "-o", str(tmp_path / "rep"), "--capability", str(bad)]) == 2
    assert "--capability: classes[0].released: missing" in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()
    (tmp_path / "x.json").write_text("{not json")
    assert main(["report", "--capability", str(tmp_path / "x.json")]) == 2
    assert "--capability: cannot read" in capsys.readouterr().err
