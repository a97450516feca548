"""Fixtures shared by several test modules."""

import os

import pytest

from empc import bench


@pytest.fixture(scope="session")
def tools():
    """The cross toolchain and qemu (``empc bench``); CI must have them."""
    try:
        return bench.find_tools()
    except bench.BenchError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI: {exc}")
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def quick_run(tools, tmp_path_factory):
    """One ``empc bench --quick`` of the shipped nutrunner config: ``(doc, workdir)``."""
    from empc.config import load_config

    try:
        bench.fetch_daqp()
    except bench.BenchError as exc:
        if "could not be fetched" in str(exc):
            pytest.skip(f"network: {exc}")
        raise
    wd = tmp_path_factory.mktemp("bench")
    doc = bench.run_bench(load_config(), 168.0, quick=True, workdir=wd, progress=lambda s: None)
    return doc, wd
