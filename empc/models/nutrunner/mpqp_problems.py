"""The nutrunner's tightening mpQPs shipped in ``empc/data``: benchmark and regression problems
of the mpQP solver (``benchmarks/mpqp_vs_ppopt.py``, ``tests/test_mpqp*.py``).

* ``"hp60"`` — the shipped controller's tightening phase (Hp = 60, two moves): p = 9, n = 3, m = 29;
* ``"thesis"`` — the thesis's own formulation: p = 9, n = 11, m = 150.
"""

from __future__ import annotations

from ...mpqp.problem import MPQP, load_npz
from ...mpqp.problems import DATA_DIR

__all__ = ["TIGHTENING_MPQP_FILES", "tightening_mpqp"]

#: ``which`` -> file in ``empc/data``
TIGHTENING_MPQP_FILES = {"hp60": "nutrunner_tightening_hp60_hc2_mpqp.npz",
                         "thesis": "nutrunner_tightening_thesis_mpqp.npz"}


def tightening_mpqp(which: str = "hp60") -> MPQP:
    """The tightening mpQP ``which`` (``"hp60"`` or ``"thesis"``), as stored."""
    if which not in TIGHTENING_MPQP_FILES:
        raise ValueError(f"which must be one of {sorted(TIGHTENING_MPQP_FILES)}, got {which!r}")
    return load_npz(DATA_DIR / TIGHTENING_MPQP_FILES[which], name=f"nutrunner_{which}")
