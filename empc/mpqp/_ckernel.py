"""The C kernel of the mpQP exploration (``c_runtime/host/empc_mpqp_kernel.c``), built on
first use with cffi and the C compiler.

Every region of the exploration needs the same small dense computations: its rows
from the KKT system (:meth:`empc.mpqp.solver._Explorer._region`), the certificate of
its Chebyshev LP (:func:`empc.mpqp.lp._certify`), its polar points for Qhull and the
reading of Qhull's answer (:meth:`empc.mpqp.solver._Explorer._qhull_facets`), and at
degenerate facets the region's and facet's vertices, the exchange's ratio test and
the covering test, and the weak-duality bounds of the certificate
(:func:`empc.mpqp.certify.dual_bound`) (:meth:`empc.mpqp.solver._Explorer.exchange_neighbour`).  In
numpy each is a dozen calls of a few microseconds on arrays of a few tens of rows,
so the interpreter set their cost; the kernel does the same maths in one call each.
It is host-side solver code, not part of the generated controller, and it is
optional: without a working compiler, with ``EMPC_MPQP_KERNEL=0`` in the environment,
or with ``solve(..., tuning={"c_kernel": False})``, the solver runs its numpy path,
which gives the same regions up to round-off.

The compiled module is cached under ``$XDG_CACHE_HOME/empc`` (``~/.cache/empc``),
keyed by a hash of the C source, the declarations and the Python version.  It is
compiled in a temporary directory and renamed into place, so concurrent first uses
never load a half-written file.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import sys
import sysconfig
import tempfile
from pathlib import Path

__all__ = ["load", "load_error", "SOURCE"]

#: the kernel's C source (``empc/c_runtime/host``, package data)
SOURCE = Path(__file__).resolve().parents[1] / "c_runtime" / "host" / "empc_mpqp_kernel.c"

# pointers are declared void * so that ``ffi.from_buffer(array)`` (the cheapest way to
# pass a numpy array) is accepted; the C functions have the typed signatures
_CDEF = """
int empc_mpqp_region(int mk, int p, void *G, void *D, int k, void *a, int ntr, void *TE,
                     void *Te, double dscale, void *L, void *Y, void *A, void *bu, void *labels);
int empc_mpqp_lp_certify(int m, int n, void *c, void *A, void *bu, void *bl, void *x,
                         void *lam, double sc);
int empc_mpqp_polar_points(int m, int p, int lda, void *E, void *e, void *c, double r,
                           int nbox, void *slack, void *ci, void *Q);
int empc_mpqp_polar_classify(int nc, int p, void *Q, void *ci, int ns, void *simplices,
                             int nf, void *eq, void *hit, void *und, void *nund, void *mark);
int empc_mpqp_region_vertices(int nf, int p, void *eq, void *c, double r, void *V);
int empc_mpqp_facet_vertices(int nv, int p, void *V, int m, int lda, void *E, void *e, int jf,
                             void *VF);
int empc_mpqp_exchange_alpha(int k, int mk, void *L, void *G, void *a, long i, void *alpha,
                             void *pos);
int empc_mpqp_exchange_winner(int npos, void *pos, void *alpha, int p, void *Y, int nvf,
                              void *VF);
int empc_mpqp_covers(int m, int p, int lda, void *E, void *e, void *c, void *nrm, double off,
                     double tol, int nvf, void *VF);
int empc_mpqp_dual_bound(int p, int lda, void *E, void *e, int ns, void *sup, int ldd, void *D,
                         int nd, void *drows, void *ub);
"""

_STATE = {"tried": False, "module": None, "error": None}


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "empc"


def load():
    """The compiled kernel module (``.ffi``, ``.lib``), or ``None`` if it is switched off
    or cannot be built (the reason is in :func:`load_error`).  Built at most once per
    process."""
    if _STATE["tried"]:
        return _STATE["module"]
    _STATE["tried"] = True
    if os.environ.get("EMPC_MPQP_KERNEL", "1").strip() == "0":
        _STATE["error"] = "switched off by EMPC_MPQP_KERNEL=0"
        return None
    try:
        _STATE["module"] = _build_or_import()
    except Exception as ex:          # no compiler, no cffi, unwritable cache: numpy path
        _STATE["error"] = f"{type(ex).__name__}: {ex}"
        _STATE["module"] = None
    return _STATE["module"]


def load_error():
    """Why :func:`load` returned ``None`` (``None`` if it did not)."""
    return _STATE["error"]


def _build_or_import():
    src = SOURCE.read_text()
    tag = hashlib.sha256("\0".join([src, _CDEF, sys.version, sysconfig.get_platform()]).encode()).hexdigest()[:16]
    modname = f"_empc_mpqp_kernel_{tag}"
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    cache = _cache_dir()
    target = cache / (modname + suffix)
    if not target.exists():
        import cffi

        cache.mkdir(parents=True, exist_ok=True)
        ffi = cffi.FFI()
        ffi.cdef(_CDEF)
        ffi.set_source(modname, src, extra_compile_args=["-O2"], libraries=["m"])
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            built = Path(ffi.compile(tmpdir=tmp, verbose=False))
            os.replace(built, target)          # atomic: a concurrent build renames over it
    spec = importlib.util.spec_from_file_location(modname, target)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
