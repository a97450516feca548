"""Output folders (`empc build -o DIR`): only a new, empty or empc-written folder is replaced;
everything else is refused with a one-line error before the solve, nothing foreign is touched."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from empc.cli import main
from empc.outdir import OutputDirError, check_output_dir, write_output_dir

ROOT = Path(__file__).resolve().parents[1]


def _empc_folder(path: Path, files=("a.c",)) -> Path:
    """A folder as empc writes it (marker build.json listing its files)."""
    write_output_dir(path, {**{f: f"/* {f} */\n" for f in files},
                            "build.json": json.dumps({"empc_version": "0", "files": list(files)})})
    return path


@pytest.fixture
def no_solve(monkeypatch):
    """Fail if the build reaches its first stage (the refusal must come before the solve)."""
    import empc.build

    def solve(*a, **k):
        raise AssertionError("the solve started although the output folder is refused")
    monkeypatch.setattr(empc.build, "design_phases", solve)


def _build_refused(argv, capsys):
    """Run `empc build` and return (exit code, stderr)."""
    rc = main(["build", *argv])
    return rc, capsys.readouterr().err


def test_foreign_folder_is_refused_before_the_solve_and_left_intact(tmp_path, capsys, no_solve):
    proj = tmp_path / "proj"
    proj.mkdir()
    cfg = proj / "my.toml"
    cfg.write_text((ROOT / "examples" / "nutrunner.toml").read_text())
    before = cfg.read_bytes()
    rc, err = _build_refused([str(cfg), "-o", str(proj)], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and "not written by empc" in err and str(proj) in err
    assert cfg.read_bytes() == before and sorted(p.name for p in proj.iterdir()) == ["my.toml"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["proj"]  # no temporary leftovers


def test_user_file_added_to_an_empc_folder_makes_it_foreign(tmp_path, capsys, no_solve):
    out = _empc_folder(tmp_path / "gen")
    (out / "notes.txt").write_text("mine")
    rc, err = _build_refused(["-o", str(out)], capsys)
    assert rc == 2 and "'notes.txt', which empc did not write" in err and err.count("\n") == 1
    assert (out / "notes.txt").read_text() == "mine" and (out / "a.c").exists()
    (out / "notes.txt").unlink()
    (out / "sub").mkdir()  # a folder is never one of empc's files
    with pytest.raises(OutputDirError, match="'sub', which empc did not write"):
        check_output_dir(out)


def test_a_file_as_output_is_refused(tmp_path, capsys, no_solve):
    f = tmp_path / "file.txt"
    f.write_text("keep")
    rc, err = _build_refused(["-o", str(f)], capsys)
    assert rc == 2 and "is a file, not a folder" in err and err.count("\n") == 1
    assert f.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_a_symlink_as_output_is_refused(tmp_path):
    target = _empc_folder(tmp_path / "real")
    link = tmp_path / "link"
    link.symlink_to(target)
    with pytest.raises(OutputDirError, match="symbolic link"):
        check_output_dir(link)


def test_bad_marker_is_foreign(tmp_path):
    out = tmp_path / "gen"
    out.mkdir()
    (out / "build.json").write_text('{"name": "not empc"}')
    with pytest.raises(OutputDirError, match="not written by empc"):
        check_output_dir(out)
    (out / "build.json").write_text("not json")
    with pytest.raises(OutputDirError, match="not written by empc"):
        check_output_dir(out)


def test_empty_and_empc_folders_are_replaced_atomically_without_leftovers(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    write_output_dir(empty, {"x.c": "1\n", "build.json": '{"empc_version": "0", "files": ["x.c"]}'})
    assert sorted(p.name for p in empty.iterdir()) == ["build.json", "x.c"]
    old = _empc_folder(tmp_path / "gen", files=("a.c", "b.c"))
    write_output_dir(old, {"c.c": "3\n", "build.json": '{"empc_version": "0", "files": ["c.c"]}'})
    assert sorted(p.name for p in old.iterdir()) == ["build.json", "c.c"]  # a.c, b.c are gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "gen"]  # no .tmp-/.old- folders


def test_permissions_follow_the_umask(tmp_path):
    prev = os.umask(0o022)
    try:
        out = _empc_folder(tmp_path / "a" / "gen")
    finally:
        os.umask(prev)
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert stat.S_IMODE(out.parent.stat().st_mode) == 0o755
    assert stat.S_IMODE((out / "a.c").stat().st_mode) == 0o644
    prev = os.umask(0o077)
    try:
        out2 = _empc_folder(tmp_path / "private")
    finally:
        os.umask(prev)
    assert stat.S_IMODE(out2.stat().st_mode) == 0o700
    assert stat.S_IMODE((out2 / "a.c").stat().st_mode) == 0o600


def test_a_failed_write_changes_nothing(tmp_path):
    out = _empc_folder(tmp_path / "gen")
    with pytest.raises(ValueError, match="plain file name"):
        write_output_dir(out, {"../escape.c": "x"})
    assert (out / "a.c").read_text() == "/* a.c */\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen"]


def test_read_only_destination_gives_a_one_line_error(tmp_path):
    """A read-only file system (mounting needs privileges a test does not have, so a
    non-root user and a mode 0555 folder stand in; root bypasses modes, then /proc is used,
    which is read-only for everyone)."""
    if os.geteuid() == 0:
        dest = Path("/proc/empc-out")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        dest = ro / "gen"
    r = subprocess.run([sys.executable, "-m", "empc.cli", "build", "-o", str(dest)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("empc: error: output folder: ") and "not writable" in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr and r.stdout == ""


def test_dot_names_the_current_folder(tmp_path, monkeypatch):
    gen = _empc_folder(tmp_path / "gen")
    monkeypatch.chdir(gen)
    write_output_dir(".", {"n.c": "1\n", "build.json": '{"empc_version": "0", "files": ["n.c"]}'})
    assert sorted(p.name for p in (tmp_path / "gen").iterdir()) == ["build.json", "n.c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen"]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gen" / "mine.txt").write_text("x")
    with pytest.raises(OutputDirError, match="mine.txt"):
        check_output_dir("gen/../gen")
