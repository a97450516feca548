"""Exact multi-parametric quadratic programming (the explicit-MPC core of empc).

>>> from empc.mpqp import MPQP, solve, verify
>>> sol = solve(MPQP(H, f, F, A, b, B, theta_min, theta_max))   # doctest: +SKIP
>>> sol.complete, sol.certificate["reason"]                       # doctest: +SKIP
"""

from .problem import MPQP, load_npz
from .solution import CriticalRegion, MPQPSolution
from .solver import (solve, InfeasibleProblemError, NotPositiveDefiniteError,
                     IncompleteSolutionWarning, LowerDimensionalFeasibleSetError)
from .verify import verify, VerificationReport, online_solve

__all__ = ["MPQP", "load_npz", "CriticalRegion", "MPQPSolution", "solve", "verify",
           "VerificationReport", "online_solve", "InfeasibleProblemError",
           "NotPositiveDefiniteError", "IncompleteSolutionWarning", "LowerDimensionalFeasibleSetError"]
