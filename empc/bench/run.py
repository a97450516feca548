"""``run_bench``: every measurement of one config, returned as the JSON document."""

from __future__ import annotations

import hashlib
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from .bound import compose
from .memory import memory_model
from .memrun import memory_runs
from .daqp import DAQP_VERSION, fetch_daqp, measure_daqp
from .harness import compile_arm, harness_sources, host_build, host_run, link_arm, write_ctl_tables
from .points import (MAX_REGION_CENTRES, clamp_pairs, deepest_thetas, leaf_of, leaf_paths, leaf_points,
                     region_centres)
from .qemu import measure_target, parse_console, split_init_calls
from .scenarios import record_scenarios, scenarios_supported
from .sizes import address_taken, all_symbols, linked_of, linked_size, object_sizes, static_stack
from .tools import STRICT_FLAGS, TARGET_OPT, BenchError, find_tools

__all__ = ["run_bench"]


def _stats(a) -> dict:
    a = np.asarray(a, float)
    return {"median": float(np.median(a)), "max": float(np.max(a)), "min": float(np.min(a)), "n": int(a.size)}


def _undriven_depth(tree, driven_nodes) -> int | None:
    """Deepest leaf of ``tree`` not in ``driven_nodes`` (``None`` if every leaf is driven)."""
    seen = set(int(n) for n in driven_nodes)
    d = [len(path) for node, path in leaf_paths(tree) if node not in seen]
    return max(d) if d else None


def run_bench(cfg, clock_mhz: float = 168.0, quick: bool = False, workdir: Path | None = None,
              daqp_cache: Path | None = None, daqp_phase: str | None = None, progress=print,
              memory: str = "stm32f4-flash") -> dict:
    """Run every measurement and return the JSON document (see the module docstring).

    Parameters
    ----------
    cfg : Config
    clock_mhz : float
        Target clock for the verdict: ``budget_fraction`` = worst-case cycle estimate ÷
        (clock × Ts).
    quick : bool
        Shorter runs, fewer worst-case points and DAQP parameters (for tests).
    workdir : path, optional
        Where builds and ELFs go (default: a new temporary folder, left in place).
    daqp_cache : path, optional
        Cache of DAQP's sdist (default ``EMPC_BENCH_CACHE`` or ``~/.cache/empc/bench``).
    daqp_phase : str, optional
        The phase whose condensed QP DAQP solves online (default: the phase whose explicit
        law has the most regions).
    memory : str
        Memory model of the ``*_bound`` figures (:data:`empc.bench.memory.MEMORY_MODELS`):
        ``"zero-wait"`` or ``"stm32f4-flash"`` (then also the SRAM placement variant; needs
        the Python package ``unicorn`` for the data-address trace).
    """
    if not (isinstance(clock_mhz, (int, float)) and math.isfinite(clock_mhz) and clock_mhz > 0):
        raise ValueError(f"--clock-mhz: must be a positive number, got {clock_mhz!r}")
    model = memory_model(memory, clock_mhz)
    from ..build import build, controller_parts
    from ..codegen.controller import controller_cdef
    from ..cosim import build_c_controller

    scenarios_supported(cfg)
    t_start = time.perf_counter()
    tools = find_tools()
    cmds: list[str] = []
    root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="empc_bench_"))
    root.mkdir(parents=True, exist_ok=True)
    daqp_src = fetch_daqp(daqp_cache, cmds)          # fail early on the network
    progress(f"building {cfg.name} ...")
    res = build(cfg, root / "ctl")
    ctl_dir = res.out_dir
    name, ny, nu = cfg.name, len(cfg.sensor.outputs), len(cfg.plant.input_names)
    phases, switches, initial = controller_parts(cfg, res.designs, res.trees, res.fixed)
    cdef = controller_cdef(name, phases, switches, res.observer, cfg.Ts, cfg.sensor.outputs,
                           cfg.plant.input_names, initial)
    ctl = build_c_controller(ctl_dir, cdef, name, ny, nu, workdir=root)
    progress("recording closed-loop scenarios ...")
    recs = record_scenarios(cfg, res, ctl, quick)

    # worst-case parameters per phase with a tree: the deepest-leaf cell centres (and the
    # worst recorded θ), every leaf at a feasible interior point of its region, the clamp
    # pairs, and every critical region's centre (where DAQP is driven too)
    law_sets, law_meta, law_shapes, daqp_extra = [], [], [], []
    for ph_i, (d, tree) in enumerate(zip(res.designs, res.trees)):
        p = len(d.cmpc.theta_names)
        rec_th = np.vstack([r.theta[r.phase == ph_i, :p] for r in recs])
        rec_th = rec_th[np.all(np.isfinite(rec_th), axis=1)]
        th, depth = deepest_thetas(tree, 4 if quick else 16, rec_th)
        n_deep = th.shape[0]
        lth, lnode, ldepth, lfeas = leaf_points(tree, limit=16 if quick else None)
        cp = clamp_pairs(tree)
        parts = [th, lth, cp]
        cen = region_centres(d, 20 if quick else MAX_REGION_CENTRES) if tree.stats.n_regions > 1 else th[:0]
        parts.append(cen)
        daqp_extra.append(np.vstack([th, cen]))
        th = np.vstack(parts)
        # float32 laws are driven directly; Q31 laws through the controller's float adapter
        # (the path the step takes), wrapped in bench_data.c
        q31_law = res.fixed is not None and res.fixed[ph_i] is not None
        fn = f"bench_phase_law_{ph_i}" if q31_law else f"{name}_{d.spec.name}_law_step_f32"
        law_sets.append((fn, th, tree.n_u, ph_i))
        law_meta.append({"phase": d.spec.name, "tree_depth": int(tree.stats.depth),
                         "depths_driven": [int(x) for x in depth],
                         "n_leaves": int(np.sum(tree.node_jump == 0)), "n_leaves_driven": int(lth.shape[0]),
                         "n_leaves_feasible_point": int(lfeas.sum()),
                         "leaf_depth_max_feasible": int(ldepth[lfeas].max()) if lfeas.any() else None,
                         # leaves with no point clear of float32 rounding (slivers): their depth
                         "leaf_depth_max_not_driven": _undriven_depth(tree, lnode),
                         "n_region_centres": int(cen.shape[0])})
        law_shapes.append({"slices": (n_deep, lth.shape[0], cp.shape[0], cen.shape[0]),
                           "leaf_node": lnode, "leaf_feasible": lfeas, "deep_node": leaf_of(
                               tree, np.clip(th[:n_deep].astype(float), tree.theta_min, tree.theta_max))})

    # ---------------- host timing of the controller
    hdir = root / "host"
    hdir.mkdir()
    files = harness_sources()
    for fn, text in files.items():
        (hdir / fn).write_text(text)
    write_ctl_tables(hdir, name, ny, nu, recs, law_sets)
    ctl_sources = sorted(ctl_dir.glob("*.c"))
    reps = 30 if quick else 200
    progress("host timing ...")
    exe = hdir / "bench_host_ctl"
    host_build(tools, [*ctl_sources, hdir / "bench_data.c", hdir / "host_main.c"], [ctl_dir, hdir], exe, log=cmds)
    timer_ns, host_ns, host_words = host_run(exe, reps, cmds)
    u_cffi = np.vstack([r.u for r in recs]).view(np.uint32)
    host_u = host_words[:, :nu]
    host_matches = bool(np.array_equal(host_u, u_cffi))

    # ---------------- target build of the controller
    tdir = root / "m4"
    tdir.mkdir()
    for fn, text in files.items():
        (tdir / fn).write_text(text)
    write_ctl_tables(tdir, name, ny, nu, recs, law_sets)
    obj_ctl = tdir / "obj_ctl"
    obj_ctl.mkdir()
    progress("cross-compiling for the Cortex-M4F ...")
    ctl_objs = compile_arm(tools, ctl_sources, obj_ctl, [ctl_dir], [*STRICT_FLAGS, *TARGET_OPT, "-fstack-usage"], cmds)
    obj_h = tdir / "obj_harness"
    obj_h.mkdir()
    h_objs = compile_arm(tools, [tdir / "startup.c", tdir / "ctl_main.c", tdir / "bench_data.c"], obj_h,
                          [ctl_dir, tdir], [*STRICT_FLAGS, *TARGET_OPT], cmds)
    elf = tdir / f"bench_{name}.elf"
    link_arm(tools, [*h_objs, *ctl_objs], elf, tdir / "an386.ld", cmds)
    size_ctl = object_sizes(tools, ctl_objs, cmds)
    law_objs = [o for o in ctl_objs if o.stem.endswith("_law")]
    progress("counting Cortex-M4 instructions under qemu ...")
    t0 = time.perf_counter()
    obs_objs = [o for o in ctl_objs if o.stem.endswith("_obs") or o.stem.startswith("empc_obs_") or o.stem == "empc_fixed"]
    groups = {"harness": h_objs, "law": law_objs, "observer": obs_objs,
              "supervisor": [o for o in ctl_objs if o not in law_objs and o not in obs_objs]}
    seg, console, dis, n_logged = measure_target(tools, elf, groups, cmds)
    qemu_s = time.perf_counter() - t0
    mem_runs = {}
    if model is not None:
        mem_runs = memory_runs(tools, model, elf, dis, groups, seg, ctl_sources, ctl_dir, tdir, h_objs,
                               progress, cmds)
    stack_words, out_words = parse_console(console)
    n_samples = sum(r.y.shape[0] for r in recs)
    n_law = sum(th.shape[0] for _, th, _, _ in law_sets)
    n_calls = len(recs) + n_samples + n_law
    if seg.instructions.size != n_calls:
        raise BenchError(f"qemu trace: {seg.instructions.size} measured calls, expected {n_calls}")
    # the harness measures the controller's init before each run as a call of its own
    seg, seg_init = split_init_calls(seg, [r.y.shape[0] for r in recs])
    for v in mem_runs.values():
        v["seg"] = split_init_calls(v["seg"], [r.y.shape[0] for r in recs])[0]
    step_words = out_words[: n_samples * (nu + 2)].reshape(n_samples, nu + 2)
    m4_u_matches = bool(np.array_equal(step_words[:, :nu], u_cffi))
    m4_matches_host = bool(np.array_equal(step_words, host_words))

    # law driven directly: compare with the Python tree
    o = n_samples * (nu + 2)
    law_direct = []
    k0 = n_samples
    for (fn, th, n_out, ph_i), meta in zip(law_sets, law_meta):
        w = out_words[o: o + th.shape[0] * (n_out + 2)].reshape(th.shape[0], n_out + 2)
        o += th.shape[0] * (n_out + 2)
        tr = res.trees[ph_i]
        U, _, _ = tr.evaluate_batch(th.astype(float))
        # the law index at the point the C walks: clamped to the float32 box of its tables
        law_py = tr.walk(np.clip(th.astype(float), tr.theta_min.astype(np.float32), tr.theta_max.astype(np.float32)))
        # size of the terms the float32 law sums, sum_j |K_j theta_j| + |k|: float32 rounding
        # of tables and sums is relative to it
        thc = np.clip(th.astype(float), tr.theta_min, tr.theta_max)
        mag = np.abs(tr.K[law_py] * thc[:, None, :]).sum(axis=2) + np.abs(tr.k[law_py])
        cnt = seg.instructions[k0: k0 + th.shape[0]]
        clo, chi = seg.cycles_lo[k0: k0 + th.shape[0]], seg.cycles_hi[k0: k0 + th.shape[0]]
        k0 += th.shape[0]
        meta.update({"function": fn, "n_theta": int(th.shape[0]),
                     "deepest_leaf_reached": bool(max(meta["depths_driven"]) == meta["tree_depth"]),
                     "instructions_max": int(cnt.max()), "instructions_min": int(cnt.min()),
                     "cycles_est_max": int(chi.max()), "cycles_est_low_of_max": int(clo[np.argmax(chi)]),
                     "law_index_matches_python": bool(np.array_equal(w[:, n_out + 1].astype(int), law_py)),
                     "law_index_mismatches": [int(i) for i in np.flatnonzero(w[:, n_out + 1].astype(int) != law_py)],
                     "u_max_abs_diff_vs_python": float(np.max(np.abs(w[:, :n_out].view(np.float32) - U))),
                     "u_max_rel_diff_vs_python": float(np.max(np.abs(w[:, :n_out].view(np.float32) - U)
                                                              / np.maximum(mag, 1e-30)))})
        law_direct.append(meta)

    steps = slice(0, n_samples)
    ins_step = seg.instructions[steps]
    lo_step, hi_step = seg.cycles_lo[steps], seg.cycles_hi[steps]
    law_i, law_lo, law_hi, law_mac = (a[steps] for a in seg.by_category["law"])
    # where the instructions of a step go: law, observer (empc_obs_*, empc_fixed and the
    # generated observer glue), supervisor (empc_supervisor, empc_controller and the generated
    # controller glue), library (memcpy and friends)
    by_cat = {c: v[0][steps] for c, v in seg.by_category.items()}
    k_worst = int(np.argmax(ins_step))
    breakdown = {"worst_recorded_step": {c: int(v[k_worst]) for c, v in by_cat.items()},
                 "max": {c: int(v.max()) for c, v in by_cat.items()},
                 "median": {c: float(np.median(v)) for c, v in by_cat.items()}}
    rest_i, rest_lo, rest_hi = ins_step - law_i, lo_step - law_lo, hi_step - law_hi
    law_dir_i = max(m["instructions_max"] for m in law_direct) if law_direct else 0
    law_dir_hi = max(m["cycles_est_max"] for m in law_direct) if law_direct else 0
    law_dir_lo = max(m["cycles_est_low_of_max"] for m in law_direct) if law_direct else 0
    worst_i = int(max(ins_step.max(), rest_i.max() + max(law_i.max(), law_dir_i)))
    worst_hi = int(max(hi_step.max(), rest_hi.max() + max(law_hi.max(), law_dir_hi)))
    worst_lo = int(max(lo_step.max(), rest_lo.max() + max(law_lo.max(), law_dir_lo)))

    # the structural bound (empc.bench.bound): worst rest + the largest law bound
    zb = compose(seg, n_samples, law_sets, law_shapes)
    for meta, bi, bh in zip(law_direct, zb["laws"]["instructions"], zb["laws"]["cycles_hi"]):
        meta.update({"instructions_bound": bi, "cycles_est_bound": bh})
    # multiplies (one per multiply-add of the maths) of the composed worst step: the rest of
    # the worst-rest sample and the law call with the most multiplies
    macs_worst = int(seg.macs[steps][zb["k_rest"]] - law_mac[zb["k_rest"]]
                     + max(int(seg.macs[n_samples:].max()) if seg.macs.size > n_samples else 0, int(law_mac.max())))

    # memory
    su = sorted(obj_ctl.glob("*.su"))
    taken = address_taken(tools, ctl_objs)
    stk = static_stack(dis, su, f"{name}_step", {t for t in taken if t in dis.calls})
    state_bytes = int(stack_words[2])
    stack_measured = int(stack_words[0] - stack_words[1])

    # ---------------- DAQP
    dr = measure_daqp(tools, res, recs, daqp_extra, daqp_phase, quick, root, files, daqp_src, ctl_sources,
                      ctl_dir, name, reps, progress, cmds)
    names = [d.spec.name for d in res.designs]
    dq, theta_qp, n_qp_recorded, cold = dr.design, dr.theta, dr.n_recorded, dr.cold
    dhost_ns, lhost_ns, d_ins, d_lo, d_hi = dr.host_ns, dr.law_host_ns, dr.instructions, dr.cycles_lo, dr.cycles_hi
    flags, iters, du, disagree = dr.exitflags, dr.iterations, dr.u_diffs, dr.disagreements
    size_daqp, daqp_lib, daqp_linked, dstack, n_dlogged = dr.size, dr.library_bytes, dr.linked, dr.stack, dr.n_logged
    ctl_linked = linked_of(tools, elf, all_symbols(ctl_objs, tools))
    ctl_lib = linked_size(tools, elf, all_symbols([*ctl_objs, *h_objs], tools))

    budget_cycles = clock_mhz * 1e6 * cfg.Ts
    budget_fraction = worst_hi / budget_cycles
    daqp_worst_i = int(d_ins.max())
    daqp_worst_hi = int(d_hi.max())
    law_worst_i = int(max(law_i.max(), law_dir_i))
    # an online-MPC controller: the same observer and supervisor, DAQP instead of the law
    daqp_step_i = int(rest_i.max()) + daqp_worst_i
    host_lo = host_ns[:, 0]

    # ---------------- bounds under each memory model
    law_bound_i = max(b["bound"] for b in zb["laws"]["instructions"])
    bound_doc = {
        "m4_instructions_bound": int(zb["instructions"]), "m4_law_instructions_bound": int(law_bound_i),
        "m4_rest_instructions_bound": int(zb["rest"]["instructions"]),
        "m4_cycles_bound_zero_wait": int(zb["cycles_hi"]), "m4_cycles_bound_zero_wait_low": int(zb["cycles_lo"]),
        "memory_model": memory, "macs_worst": macs_worst,
    }
    variants = {"zero-wait": zb}
    mem_doc = {}
    for vname, v in mem_runs.items():
        vb = compose(v["seg"], n_samples, law_sets, law_shapes)
        variants[vname] = vb
        key = vname.replace("-", "_").replace("+", "_")
        mem_doc[key] = {"cycles_bound": int(vb["cycles_hi"]), "cycles_bound_low": int(vb["cycles_lo"]),
                        "instructions_bound": int(vb["instructions"]),
                        "budget_fraction_bound": vb["cycles_hi"] / budget_cycles,
                        "rest_cycles_max": int(vb["rest"]["cycles_hi"]),
                        "law_cycles_bound": {d.spec.name: int(b["bound"])
                                             for d, b in zip(res.designs, vb["laws"]["cycles_hi"])},
                        "recorded_cycles_max": int(v["seg"].cycles_hi[:n_samples].max()),
                        "counts": v["counts"],
                        **{k: x for k, x in v.items() if k not in ("seg", "counts")}}
    sel = variants[memory] if memory in variants else zb
    bound_doc.update({
        "m4_cycles_bound": int(sel["cycles_hi"]), "m4_cycles_bound_low": int(sel["cycles_lo"]),
        "budget_fraction_bound": sel["cycles_hi"] / budget_cycles,
        "budget_fraction_bound_zero_wait": zb["cycles_hi"] / budget_cycles,
        # the core's work per multiply-add (zero wait states: independent of the memory)
        "cycles_per_mac": zb["cycles_hi"] / max(macs_worst, 1),
        "cycles_per_mac_memory_model": sel["cycles_hi"] / max(macs_worst, 1),
        "instructions_per_mac": zb["instructions"] / max(macs_worst, 1),
        "memory": mem_doc,
        "goal_budget_fraction_bound_le_0_10": bool(sel["cycles_hi"] / budget_cycles <= 0.10),
        "goal_cycles_per_mac_le_6": bool(zb["cycles_hi"] / max(macs_worst, 1) <= 6.0),
    })
    if memory + "+sram" in variants:
        sv = variants[memory + "+sram"]
        bound_doc.update({"m4_cycles_bound_sram": int(sv["cycles_hi"]),
                          "budget_fraction_bound_sram": sv["cycles_hi"] / budget_cycles,
                          "goal_budget_fraction_bound_sram_le_0_06": bool(sv["cycles_hi"] / budget_cycles <= 0.06)})
    # DAQP cold and warm, against the law's bound; the full step against the same rest + DAQP
    d_cold = cold.astype(bool)
    daqp_cold_i = int(d_ins[d_cold].max()) if d_cold.any() else None
    daqp_warm_i = int(d_ins[~d_cold].max()) if (~d_cold).any() else None
    rest_bound_i = int(zb["rest"]["instructions"])
    bound_doc.update({
        "daqp_m4_instructions_max_cold": daqp_cold_i, "daqp_m4_instructions_max_warm": daqp_warm_i,
        "daqp_m4_instructions_median_cold": float(np.median(d_ins[d_cold])) if d_cold.any() else None,
        "daqp_m4_instructions_median_warm": float(np.median(d_ins[~d_cold])) if (~d_cold).any() else None,
        "daqp_ratio_law_bound_cold": daqp_cold_i / law_bound_i if daqp_cold_i else None,
        "daqp_ratio_law_bound_warm": daqp_warm_i / law_bound_i if daqp_warm_i else None,
        "daqp_ratio_law_max_cold": daqp_cold_i / law_worst_i if daqp_cold_i else None,
        "daqp_ratio_law_max_warm": daqp_warm_i / law_worst_i if daqp_warm_i else None,
        "daqp_step_instructions_cold": rest_bound_i + daqp_cold_i if daqp_cold_i else None,
        "daqp_step_instructions_warm": rest_bound_i + daqp_warm_i if daqp_warm_i else None,
        "daqp_ratio_step_bound_cold": (rest_bound_i + daqp_cold_i) / zb["instructions"] if daqp_cold_i else None,
        "daqp_ratio_step_bound_warm": (rest_bound_i + daqp_warm_i) / zb["instructions"] if daqp_warm_i else None,
        "goal_daqp_ratio_ge_20_cold_and_warm": bool(daqp_cold_i and daqp_warm_i and daqp_cold_i / law_worst_i >= 20
                                                    and daqp_warm_i / law_worst_i >= 20),
    })

    per_scenario = []
    k = 0
    for r in recs:
        n = r.y.shape[0]
        sl = slice(k, k + n)
        per_scenario.append({
            "name": r.name, "description": r.description, "samples": int(n),
            "samples_in_phase": {d.spec.name: int(np.sum(r.phase == i)) for i, d in enumerate(res.designs)},
            "host_step_ns_median": float(np.median(host_lo[sl])), "host_step_ns_max": int(host_lo[sl].max()),
            "m4_instructions_median": float(np.median(ins_step[sl])), "m4_instructions_max": int(ins_step[sl].max()),
            "m4_law_instructions_max": int(law_i[sl].max()),
            "m4_cycles_est_max": int(hi_step[sl].max()),
            "m4_instructions_max_at": {"sample": int(np.argmax(ins_step[sl])),
                                       "phase": names[int(r.phase[int(np.argmax(ins_step[sl]))])]},
            "m4_instructions_max_by_phase": {names[i]: int(ins_step[sl][r.phase == i].max())
                                             for i in range(len(names)) if np.any(r.phase == i)},
            "final_u": float(r.u[-1, 0]),
        })
        k += n

    doc = {
        "empc_version": _version(), "config": str(cfg.source), "config_sha256": cfg.digest,
        "controller": name, "quick": bool(quick), "clock_mhz": float(clock_mhz), "Ts_s": cfg.Ts,
        "budget_cycles": float(budget_cycles),
        "host_step_ns_median": float(np.median(host_lo)), "host_step_ns_max": int(host_lo.max()),
        "host_step_ns_max_raw": int(host_ns[:, 1].max()), "host_reps": reps, "host_timer_overhead_ns": timer_ns,
        "host_u_matches_cffi": host_matches,
        # per sample of every scenario, in order (the report's histograms)
        "host_step_ns_samples": [int(v) for v in host_lo],
        "m4_instructions_samples": [int(v) for v in ins_step],
        "m4_cycles_est_samples": [int(v) for v in hi_step],
        "m4_instructions_max": worst_i, "m4_instructions_recorded_max": int(ins_step.max()),
        "m4_instructions_median": float(np.median(ins_step)),
        "m4_law_instructions_max": law_worst_i, "m4_rest_instructions_max": int(rest_i.max()),
        "m4_cycles_est_max": worst_hi, "m4_cycles_est_low_of_max": worst_lo,
        "m4_cycles_est_median": float(np.median(hi_step)),
        # the controller's init before each run, measured on its own (no sample's cost)
        "m4_init_instructions_max": int(seg_init.instructions.max()),
        "m4_init_cycles_est_max": int(seg_init.cycles_hi.max()),
        "m4_u_matches_cffi": m4_u_matches, "m4_outputs_match_host": m4_matches_host,
        "m4_instructions_by_part": breakdown,
        "worst_case_laws": law_direct,
        "budget_fraction": budget_fraction, "budget_margin": 1.0 - budget_fraction,
        "budget_fraction_low": worst_lo / budget_cycles,
        "verdict": ("fits" if budget_fraction <= 1.0 else "does not fit") + f" in {cfg.Ts * 1e3:g} ms at {clock_mhz:g} MHz",
        "goal_budget_fraction_le_0_10": bool(budget_fraction <= 0.10),
        "flash_bytes": size_ctl["flash"], "ram_bytes": size_ctl["ram"] + state_bytes,
        "ram_static_bytes": size_ctl["ram"], "state_bytes": state_bytes,
        "flash_library_bytes": ctl_lib, "size": size_ctl, "flash_linked_bytes": ctl_linked["flash"],
        "stack_bytes": stk["bytes"], "stack_chain": stk["chain"], "stack_frames": stk["frames"],
        "stack_functions_without_su": stk["functions_without_su"],
        "stack_measured_bytes": stack_measured,
        "daqp_version": DAQP_VERSION, "daqp_sdist_sha256": _sha256(daqp_src.parent.parent / f"daqp-{DAQP_VERSION}.tar.gz"), "daqp_phase": dq.spec.name, "daqp_precision": "single",
        "daqp_n_theta": int(theta_qp.shape[0]),
        "daqp_host_ns_median": float(np.median(dhost_ns[:, 0])), "daqp_host_ns_max": int(dhost_ns[:, 0].max()),
        "host_law_ns_median": float(np.median(lhost_ns[:, 0])), "host_law_ns_max": int(lhost_ns[:, 0].max()),
        "daqp_m4_instructions_max": daqp_worst_i,
        "daqp_n_theta_recorded": int(n_qp_recorded),
        "daqp_n_cold_starts": int(cold.sum()),
        "daqp_m4_instructions_max_recorded": int(d_ins[:n_qp_recorded].max()),
        "daqp_m4_instructions_max_worst_case_thetas": int(d_ins[n_qp_recorded:].max()),
        "daqp_m4_instructions_max_feasible": int(d_ins[flags > 0].max()) if np.any(flags > 0) else None, "daqp_m4_instructions_median": float(np.median(d_ins)),
        "daqp_m4_cycles_est_max": daqp_worst_hi, "daqp_m4_cycles_est_low_of_max": int(d_lo[np.argmax(d_hi)]),
        "daqp_budget_fraction": daqp_worst_hi / budget_cycles,
        "daqp_iterations_max": int(iters.max()), "daqp_exitflags": sorted({int(f) for f in flags}),
        "daqp_u_max_abs_diff_vs_python": float(max(du)) if du else None,
        "daqp_feasibility_disagreements_vs_python": disagree,
        "daqp_exitflag_counts": {str(int(f)): int(np.sum(flags == f)) for f in np.unique(flags)},
        "daqp_flash_bytes": size_daqp["flash"], "daqp_ram_static_bytes": size_daqp["ram"],
        "daqp_heap_bytes": int(dstack[2]), "daqp_ram_bytes": size_daqp["ram"] + int(dstack[2]),
        "daqp_flash_library_bytes": daqp_lib, "daqp_flash_linked_bytes": daqp_linked["flash"],
        "daqp_stack_measured_bytes": int(dstack[0] - dstack[1]),
        "daqp_instructions_ratio_law": daqp_worst_i / law_worst_i,
        "daqp_instructions_ratio": daqp_step_i / worst_i,
        "goal_daqp_ratio_ge_20": bool(daqp_worst_i / law_worst_i >= 20.0),
        **bound_doc,
        "per_scenario": per_scenario,
        "qemu_instructions_logged": n_logged + n_dlogged, "qemu_seconds": qemu_s,
        "commands": cmds, "seconds": time.perf_counter() - t_start,
    }
    return doc


def _sha256(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _version() -> str:
    from .. import __version__
    return __version__


