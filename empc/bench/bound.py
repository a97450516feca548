r"""The worst-case step, composed from the measured calls (structural bound).

A step is the rest (observer, supervisor, resets, glue: everything but the law) plus one
law evaluation. The bench measures the rest at every recorded sample — the closed-loop
scenarios pass every phase switch (supervisor, reset and the new phase's law in one sample)
and the bad-reading scenario puts NaN, ±Inf and out-of-range readings at each switch and
every 20th sample — and the law at every leaf of every tree:

* :func:`law_bound` of a phase: the most expensive driven call (every leaf at a feasible
  interior point of its region, the cells without one at their centre, the deepest-leaf
  cell centres, every region centre) plus the clamp's cost for all coordinates (measured
  per coordinate and side from :func:`empc.bench.points.clamp_pairs`; the clamp is a
  straight loop over the coordinates, so the costs add) plus the FALLBACK path's excess
  over the feasible path of the same leaf (measured at the infeasible deepest-leaf points;
  the check breaks at the first violated row, so it is usually negative and counts as 0);
* the step bound: the worst rest of any recorded sample plus the largest law bound of any
  phase, :math:`\max_k \text{rest}_k + \max_\phi \text{law}_\phi` — whichever law a sample
  may reach.

The same composition is made for instructions, for the cycle estimate (zero wait states)
and for each memory model, each from its own per-call costs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["law_bound", "step_bound"]


def law_bound(cost: np.ndarray, slices: tuple[int, int, int, int], leaf_node: np.ndarray,
              leaf_feasible: np.ndarray, deep_node: np.ndarray) -> dict:
    """Bound of one phase's law from the per-call ``cost`` of its driven parameters.

    ``cost`` is ordered as the law set of :func:`empc.bench.run.run_bench`: the deepest-leaf
    points (``slices[0]``), one point per leaf (``slices[1]``, at ``leaf_node``, feasible
    where ``leaf_feasible``), the clamp pairs (``slices[2]`` = 4 p rows), the region centres.
    Returns ``{"driven_max", "clamp_extra", "fallback_extra", "bound"}``.
    """
    cost = np.asarray(cost, np.int64)
    n_deep, n_leaf, n_cp, _ = slices
    deep = cost[:n_deep]
    leaf = cost[n_deep:n_deep + n_leaf]
    cp = cost[n_deep + n_leaf:n_deep + n_leaf + n_cp].reshape(-1, 4)
    clamp = int(np.maximum(np.maximum(cp[:, 1] - cp[:, 0], cp[:, 3] - cp[:, 2]), 0).sum()) if cp.size else 0
    feas_cost = {int(n): int(c) for n, c, f in zip(leaf_node, leaf, leaf_feasible) if f}
    fb = [int(c) - feas_cost[int(n)] for n, c in zip(deep_node, deep) if int(n) in feas_cost]
    fallback = max([0, *fb])
    driven = int(cost.max())
    return {"driven_max": driven, "clamp_extra": clamp, "fallback_extra": fallback,
            "bound": driven + clamp + fallback}


def step_bound(rest: np.ndarray, step: np.ndarray, law_bounds: list[int]) -> int:
    """``max(worst recorded step, worst rest + largest law bound)``."""
    return int(max(int(np.max(step)), int(np.max(rest)) + max([0, *law_bounds])))


def compose(seg, n_samples: int, law_sets: list, law_shapes: list[dict]) -> dict:
    """The bound of one measured run (:class:`~empc.bench.qemu.Segments` after the inits are
    split off): calls ``[0, n_samples)`` are the recorded steps, then each law set's calls.

    ``law_shapes[i]`` holds ``slices``, ``leaf_node``, ``leaf_feasible``, ``deep_node`` of law
    set ``i``. Returns the step bound for instructions (``instructions``), and the cycle range
    (``cycles_lo``, ``cycles_hi``), the per-phase law bounds (``laws``: lists of
    :func:`law_bound` dicts per measure), the worst rest per measure (``rest``), the worst
    law part of a recorded step and the index of the worst rest sample (``k_rest``).
    """
    steps = slice(0, n_samples)
    measures = {"instructions": (seg.instructions, seg.by_category["law"][0]),
                "cycles_lo": (seg.cycles_lo, seg.by_category["law"][1]),
                "cycles_hi": (seg.cycles_hi, seg.by_category["law"][2])}
    out = {"laws": {}, "rest": {}}
    for key, (total, law) in measures.items():
        step, rest = total[steps], total[steps] - law[steps]
        lbs, k0 = [], n_samples
        for (_, th, _, _), shape in zip(law_sets, law_shapes):
            c = total[k0:k0 + th.shape[0]]
            k0 += th.shape[0]
            lbs.append(law_bound(c, shape["slices"], shape["leaf_node"], shape["leaf_feasible"],
                                 shape["deep_node"]))
        out["laws"][key] = lbs
        out["rest"][key] = int(rest.max())
        out[key] = step_bound(rest, step, [b["bound"] for b in lbs])
        if key == "cycles_hi":
            out["k_rest"] = int(np.argmax(rest))
    return out
