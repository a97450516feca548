"""CMake: the runtime (and a generated controller, when present) builds for the host and
for a Cortex-M4F with the strict flags, and the C unit tests pass."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        if os.environ.get("CI"):
            pytest.fail(f"{tool} is required in CI (.ci/run installs it) but was not found")
        pytest.skip(f"{tool} not found (apt-get install gcc-arm-none-eabi cmake)")
    return path


def _run(cmd, cwd=None):
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_host_build_and_c_unit_tests(tmp_path):
    _need("cmake")
    _run(["cmake", "-S", ROOT, "-B", tmp_path / "b", "-DCMAKE_BUILD_TYPE=Release"])
    _run(["cmake", "--build", tmp_path / "b", "-j", "2"])
    out = _run(["ctest", "--test-dir", tmp_path / "b", "--output-on-failure"])
    assert "100% tests passed" in out and "tests failed out of 0" not in out


def test_cortex_m4f_cross_build_has_no_heap_or_stdio(tmp_path):
    _need("cmake")
    _need("arm-none-eabi-gcc")
    b = tmp_path / "m4"
    _run(["cmake", "-S", ROOT, "-B", b, "-DCMAKE_TOOLCHAIN_FILE=" + str(ROOT / "cmake/arm-none-eabi-cortex-m4f.cmake")])
    _run(["cmake", "--build", b, "-j", "2"])
    libs = sorted(b.glob("*.a"))
    assert any(p.name == "libempc_runtime.a" for p in libs)
    for lib in libs:
        assert "ARM" in _run(["arm-none-eabi-readelf", "-h", lib]).upper()
        undefined = _run(["arm-none-eabi-nm", "-u", lib])
        for sym in ("malloc", "free", "calloc", "realloc", "printf", "fprintf", "puts"):
            assert f" {sym}\n" not in undefined, f"{lib.name} calls {sym}"
