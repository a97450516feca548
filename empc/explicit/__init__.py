"""Explicit MPC law: first move, merged laws, point-location tree, fixed-point tables.

>>> from empc.explicit import simplify, build_tree             # doctest: +SKIP
>>> tree = build_tree(simplify(sol, cmpc))                      # doctest: +SKIP
>>> u, law, status = tree.evaluate(theta_phys)                  # doctest: +SKIP
"""

from .simplify import (Budget, BudgetExceededError, PiecewiseAffineLaw, clip_saturated,
                       first_move_law, law_distance, merge_laws, simplify)
from .fixed import FixedLaw, quantise_tree
from .sampling import facet_samples, region_samples
from .tree import (LawTree, TreeStats, build_tree, NO_LAW, STATUS_CLAMPED, STATUS_FALLBACK,
                   STATUS_MEAS_NAN)

__all__ = ["Budget", "BudgetExceededError", "PiecewiseAffineLaw", "clip_saturated",
           "first_move_law", "law_distance", "merge_laws", "simplify", "LawTree", "TreeStats",
           "build_tree", "FixedLaw", "quantise_tree", "region_samples", "facet_samples", "NO_LAW", "STATUS_CLAMPED", "STATUS_FALLBACK", "STATUS_MEAS_NAN"]
