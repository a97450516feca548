"""Run a block of code with single-threaded BLAS (OpenBLAS, MKL, BLIS) and restore it.

The exploration multiplies matrices of a few tens of rows, one region at a time.
A multithreaded BLAS gains nothing there, but its worker threads wake up and
spin-wait after the calls that do use them, which on a busy machine costs up to
as much CPU time as the solve itself (double integrator N=2: 38 ms of CPU with
2 OpenBLAS threads, 18 ms with 1).  :func:`single_threaded` sets every BLAS
library loaded in the process to one thread for the duration of a ``with`` block
and puts the previous thread counts back afterwards, so the caller's own BLAS
use outside :func:`empc.mpqp.solve` is unaffected.

The libraries are found in the process's memory map (``/proc/self/maps``, Linux);
elsewhere ``threadpoolctl`` is used if it is installed, otherwise nothing is
changed (the results never depend on this, only the CPU time).
"""

from __future__ import annotations

import contextlib
import ctypes

__all__ = ["single_threaded"]

#: (set, get) function pairs of the loaded BLAS libraries, found on first use;
#: ``None`` when the process's libraries cannot be listed
_CONTROLS = None
_SEARCHED = False

# (set, get) symbol names: OpenBLAS (plain, and the scipy-openblas builds numpy and
# scipy ship, with and without the 64-bit-integer suffix), MKL, BLIS
_SYMBOLS = [(f"{pre}_set_num_threads{suf}", f"{pre}_get_num_threads{suf}")
            for pre in ("openblas", "scipy_openblas") for suf in ("", "64_")]
_SYMBOLS += [("MKL_Set_Num_Threads", "MKL_Get_Max_Threads"),
             ("bli_thread_set_num_threads", "bli_thread_get_num_threads")]
_MARKERS = ("openblas", "mkl_rt", "libblis")


def _loaded_libraries():
    paths = []
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                parts = line.split(None, 5)
                if len(parts) == 6:
                    path = parts[5].strip()
                    low = path.rsplit("/", 1)[-1].lower()
                    if ".so" in low and any(m in low for m in _MARKERS) and path not in paths:
                        paths.append(path)
    except OSError:
        return None
    return paths


def _find_controls():
    paths = _loaded_libraries()
    if paths is None:
        return None
    controls = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _SYMBOLS:
            setter = getattr(lib, set_name, None)
            getter = getattr(lib, get_name, None)
            if setter is None or getter is None:
                continue
            setter.restype = None
            setter.argtypes = [ctypes.c_int]
            getter.restype = ctypes.c_int
            getter.argtypes = []
            controls.append((setter, getter))
            break
    return controls


@contextlib.contextmanager
def single_threaded():
    """Context manager: every loaded BLAS library uses one thread inside the block."""
    global _CONTROLS, _SEARCHED
    if not _SEARCHED:
        try:
            _CONTROLS = _find_controls()
        except Exception:                       # never let thread control break a solve
            _CONTROLS = []
        _SEARCHED = True
    if _CONTROLS is None:                       # no /proc/self/maps: threadpoolctl if present
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            yield
            return
        with threadpool_limits(limits=1, user_api="blas"):
            yield
        return
    saved = []
    try:
        for setter, getter in _CONTROLS:
            n = int(getter())
            if n != 1:
                setter(1)
                saved.append((setter, n))
    except Exception:
        pass
    try:
        yield
    finally:
        for setter, n in saved:
            try:
                setter(n)
            except Exception:
                pass
