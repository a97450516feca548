"""`empc report`: the campaign runs the compiled C and writes HTML, Markdown, plots and JSON."""

import json

import pytest

from empc.cli import main


@pytest.mark.slow
def test_report_writes_html_markdown_and_plots(tmp_path, capsys, quick_run):
    out = tmp_path / "rep"
    bench = tmp_path / "bench.json"
    bdoc = quick_run[0]   # a real `empc bench --quick` of the same config
    bench.write_text(json.dumps(bdoc))
    assert main(["report", "-o", str(out), "--seeds", "2", "--robust-seeds", "1", "--bench", str(bench)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["campaign.json", "report.html", "report.md", "robustness.png", "timing.png", "trajectories.png"]
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    assert "## Against the thesis" in md and "<table>" in html and "trajectories.png" in html
    assert "inside the budget" in md and f"{bdoc['budget_fraction'] * 100:.1f} %" in md
    assert f"| `m4_instructions_max` | {bdoc['m4_instructions_max']} |" in md and "| observer |" in md
    doc = json.loads((out / "campaign.json").read_text())
    mc = doc["monte_carlo"]
    assert mc["n"] == 2
    assert mc["mean"]["final_torque_Nm"] == pytest.approx(50.0, abs=0.1)
    assert mc["mean"]["joint_stop_s"] < 0.085 and mc["mean"]["peak_abs_psi_rad"] < 0.1
    stiff = [b for b in doc["baselines"] if b["scenario"] == "two_step_stiff"][0]
    assert mc["mean"]["operator_energy_J"] < 0.1 * stiff["mean"]["operator_energy_J"]
    kj = {r["label"]: r["mean"]["final_torque_Nm"] for r in doc["robustness"]}
    assert kj["k_j −10 % (54 Nm/rad)"] < 49.5 and kj["k_j +10 % (66 Nm/rad)"] > 50.5  # the known sensitivity
    for p in ("trajectories.png", "robustness.png", "timing.png"):
        assert (out / p).read_bytes()[:4] == b"\x89PNG"
    # campaign.json is the folder's marker: it lists every file, so empc may replace the folder;
    # a file the user adds makes it foreign, and a second report is refused before it runs
    assert doc["files"] == names and doc["empc_version"]
    (out / "notes.txt").write_text("mine")
    assert main(["report", "-o", str(out), "--seeds", "2"]) == 2
    assert "'notes.txt', which empc did not write" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine" and (out / "report.md").read_text() == md


def test_report_refuses_a_foreign_folder_before_the_campaign(tmp_path, capsys, monkeypatch):
    """`empc report -o DIR` never deletes a folder empc did not write (it used to rmtree it)."""
    import empc.build

    def no_build(*a, **k):
        raise AssertionError("the controller was built although the output folder is refused")

    monkeypatch.setattr(empc.build, "build", no_build)
    own = tmp_path / "proj"
    own.mkdir()
    (own / "my.toml").write_text("name = 'x'\n")
    assert main(["report", "-o", str(own), "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "was not written by empc" in err and "campaign.json" in err
    assert (own / "my.toml").read_text() == "name = 'x'\n"
    (tmp_path / "afile").write_text("data")
    assert main(["report", "-o", str(tmp_path / "afile"), "--seeds", "1"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "data"


def test_report_rejects_bad_arguments(tmp_path, capsys):
    assert main(["report", "-o", str(tmp_path / "r"), "--seeds", "0"]) == 2
    assert "--seeds: must be ≥ 1, got 0" in capsys.readouterr().err
    assert main(["report", "-o", str(tmp_path / "r"), "--bench", str(tmp_path / "nope.json")]) == 2
    assert "--bench: cannot read" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
