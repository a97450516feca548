"""``empc bench``: what one sample of the generated controller costs.

Figures, all from one run:

* **Host time** — a C timing loop (``-O3``, as the target, ``clock_gettime(CLOCK_MONOTONIC)`` around every
  call) replays readings recorded from closed-loop runs of the compiled controller
  (:func:`record_scenarios`) through ``<name>_step``.
* **Cortex-M4F instructions** — the controller and ``c_runtime`` cross-compiled with the M4F
  flags, linked into a bare-metal harness for qemu's ``mps2-an386`` (start-up, vector table,
  linker script, semihosting) and run under ``qemu-system-arm -singlestep -d exec,nochain``:
  qemu logs one line per executed instruction, streamed into :func:`count_instructions`
  (never to disk), which splits the stream at the harness's ``bench_mark()`` calls and keeps
  the instructions outside the harness. Driven by the recorded readings (bad readings
  included) and, directly, by every tree leaf at a feasible interior point
  (:func:`leaf_points`), the clamp pairs (:func:`clamp_pairs`), the deepest-leaf cell centres
  (:func:`deepest_thetas`) and the region centres.
* **Worst-case bound** — worst rest of any recorded sample + the largest law bound
  (:mod:`.bound`), for instructions, cycles and each memory model.
* **Cycle estimate** — every executed instruction is classified from the ELF's disassembly
  and priced with ARM's published Cortex-M4 timings (:data:`CYCLE_MODEL`), giving a
  ``[low, high]`` range per call; with ``--memory stm32f4-flash`` also the stalls of an
  STM32F407's flash and ART accelerator (:mod:`.memory`), driven by a Unicorn trace of
  instruction and data addresses (:mod:`.memtrace`, checked against qemu's counts), and the
  same with the hot code and tables placed in SRAM (:mod:`.placement`, :mod:`.memrun`).
* **Memory** — ``arm-none-eabi-size`` of the controller objects, the caller-owned state,
  and the stack: worst call chain from ``-fstack-usage`` and the disassembly's call graph
  (:func:`static_stack`), cross-checked by the painted-stack high-water mark on the target.
* **DAQP** — DAQP's C sources (from its PyPI source distribution, fetched at benchmark
  time and cached) solving the same condensed QP online at the same θ as the law (recorded,
  those that reach the deepest leaves, and the Chebyshev centre of every critical region,
  :func:`region_centres`), on the host
  and on the M4F, with the same figures.

Modules, one concern each: :mod:`.tools` (programs, flags, :class:`BenchError`), :mod:`.harness`
(harness sources, generated tables, compile/link/run), :mod:`.cycles` (disassembly, cycle model),
:mod:`.qemu` (trace and per-call counts), :mod:`.sizes` (sizes, static stack), :mod:`.points`
(leaves, clamp pairs and region centres), :mod:`.bound` (the worst-case composition),
:mod:`.memory` / :mod:`.memtrace` / :mod:`.placement` / :mod:`.memrun` (memory models), :mod:`.scenarios` / :mod:`.recording` (closed-loop recordings; a
plant model provides them), :mod:`.daqp` (DAQP sources and tables), :mod:`.run`
(:func:`run_bench`, the JSON document), :mod:`.report` (the summary table), :mod:`.cli`.

:func:`run_bench` returns the JSON document; :func:`add_parser` adds the CLI command.
"""

from __future__ import annotations

from .cli import add_parser, main
from .cycles import CYCLE_MODEL, KIND_CODES, Disassembly, classify, cycles_of
from .daqp import DAQP_VERSION, fetch_daqp, write_daqp_tables
from .harness import (HARNESS_PREFIX, c_floats, compile_arm, harness_sources, host_build, host_run, link_arm,
                      write_ctl_tables)
from .points import MAX_REGION_CENTRES, clamp_pairs, deepest_thetas, leaf_of, leaf_paths, leaf_points, region_centres
from .qemu import (Segments, count_instructions, measure_target, parse_console, qemu_command, split_init_calls,
                   split_segments)
from .recording import Recording
from .report import format_table
from .run import run_bench
from .scenarios import record_scenarios
from .sizes import address_taken, all_symbols, linked_of, linked_size, object_sizes, static_stack, symbols_of
from .tools import M4_FLAGS, QEMU_MACHINE, STRICT_FLAGS, TARGET_OPT, BenchError, Tools, find_tools, run_tool

__all__ = ["BenchError", "Tools", "find_tools", "run_tool", "CYCLE_MODEL", "KIND_CODES", "M4_FLAGS", "STRICT_FLAGS",
           "TARGET_OPT", "QEMU_MACHINE", "Recording", "record_scenarios", "leaf_paths", "deepest_thetas",
           "region_centres", "leaf_of", "leaf_points", "clamp_pairs", "MAX_REGION_CENTRES", "measure_target", "classify", "cycles_of", "count_instructions",
           "qemu_command", "parse_console", "Segments", "split_segments", "split_init_calls", "Disassembly",
           "static_stack", "symbols_of", "object_sizes", "all_symbols", "linked_of", "linked_size", "address_taken",
           "HARNESS_PREFIX", "harness_sources", "c_floats", "write_ctl_tables", "compile_arm", "link_arm",
           "host_build", "host_run", "DAQP_VERSION", "fetch_daqp", "write_daqp_tables", "run_bench", "add_parser",
           "main", "format_table"]
