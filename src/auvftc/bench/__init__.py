"""``auvftc bench``: runtime and scaling of the controllers, the QP solvers, the
observers, the FMI layer and a full E4.2 run, in one run on one machine;
docs/performance.md has the latest figures. One module per benchmark family:

* :mod:`.qp` -- QP solvers (rnn vs osqp) on the QPs an MPC-RNN closed loop of E3.1 and
  of E4.2 passes to its solver, replayed with each backend's own warm-start chain, plus
  a constrained stress stream (E4.2 with increment limits), reported apart;
* :mod:`.controllers` -- controller step time over a grid N x Nu (MPC-RNN with each
  backend, NMPC, linear MPC; E3.2 setting, true-state feedback), the same controllers at
  N = 20, Nu = 5 in the E4.2 setting across the fault onset, a profile of the
  MPC-RNN step, and MPC-NPLT / MPC-NPLPT against NMPC and MPC-NPL on E3.1 at N = 40,
  Nu = 5 (``controllers``: control cost, MSE and step-time ratios);
* :mod:`.observers` -- KF, EKF, dual EKF step time on the E4.2 stream's measurements;
* :mod:`.fmu` -- setReal/doStep/getReal overhead on the ActuatorFaults FMU via fmpy;
* :mod:`.e4_2` -- wall time of one E4.2 run (G5, AFT MPC-RNN + dual EKF, 4 FMUs)
  through the fmpy master, split into its parts;
* :mod:`.standalone` -- the standalone C FMUs: doStep time of each unit against its
  Python FMU, instructions per step (callgrind), MPCRNN on the E4.2 stream, and the
  E4.2 master run on standalone over Python FMUs;
* :mod:`.scale` -- throughput of ``auvftc run``: runs/s with 1 and 2 workers for each
  executor (processes, Dask), CPU beside wall time, the per-run overhead;
* :mod:`.peers` -- the peers on E3.1 for N x Nu: do-mpc's NMPC (IPOPT; the same RK4
  model, cost and input bounds, Nu by move blocking) and CasADi's conic solvers (qrqp,
  osqp) on MPC-NPL's QP built in CasADi, beside MPC-RNN (also with the repeated
  trajectory linearisation) and NMPC (LM, SQP), all in one interleaved closed loop per
  case, CPU and wall time; the formulation checks (prediction, optima, QP data) fail
  the family loudly; skipped with one line without the ``peers`` extra;
* :mod:`.tables`, :mod:`.figures` -- targets, the thesis's tables beside ours, PNGs;
* :mod:`.common` -- :class:`BenchConfig`, timing hygiene (one BLAS thread, gc off in
  timed loops, medians, the machine block with the load average), statistics helpers;
* :mod:`.run` -- :func:`measure` and :func:`run_bench`, the orchestration.

Output (``bench.json``; the key names are a contract)::

    {"machine": {...}, "settings": {...},
     "qp": {"rnn_ms_median", "osqp_ms_median", "ratio_rnn_osqp", "rnn_iterations_median",
            ... "streams": {"e3_1": {...}, "e4_2": {...}}},
     "qp_stress": {... the constrained stress stream, same keys ...},
     "controller": [{"controller", "backend", "N", "Nu", "median_ms", "p95_ms", ...}],
     "controller_e4_2": [... same rows, E4.2 setting ...],
     "controllers": {"N", "Nu", "nplt_ratio_cost", "nplt_ratio_mse", "nplt_ratio_time",
                     "nplt_ratio_time_wall", "nplt_rows": {name: {...}}},
     "profile": {...}, "observer": [{"observer", "median_ms", ...}],
     "fmu_overhead_us_per_call": ..., "fmu_overhead": {...},
     "e4_2_wall_s": ..., "e4_2_steps": ..., "e4_2": {...},
     "standalone": {"step_us": [...], "instructions_per_step": [...],
                    "controller_e4_2": {...}, "e4_2_wall_ratio": ..., "e4_2_cpu_ratio": ...},
     "scale": {"runs", "steps", "rows": [{"executor", "workers", "runs_per_s", "speedup",
               "wall_s", "cpu_s", "client_cpu_s", "startup_s", ...}], "overhead": {...}},
     "peers": {"rows": [{"controller", "N", "Nu", "cpu_ms_median", "cpu_ms_p95",
                         "wall_ms_median", "wall_ms_p95", "status", ...}],
               "checks": {"prediction": {...}, "optimum": [...], "qp": [...], "ok"},
               "ratio_nmpc_dompc", "ratio_nmpc_dompc_cases",
               "ratio_mpcrnn_casadi_qp", "ratio_mpcrnn_casadi_qp_cases",
               "trajectory_diff_m", "max_input_violation", "skipped", "failed", ...},
     "targets": [...], "thesis": {...}, "total_s": ...}

``auvftc bench --only FAMILY`` (``BenchConfig.only``; families :data:`FAMILIES`) runs
a subset; the keys of the families not run are absent (``machine``, ``settings``,
``targets``, ``thesis``, ``fmu_build_s`` and ``total_s`` are always there).

plus ``growth.png`` (controller median vs N per Nu), ``qp_times.png``,
``rnn_convergence.png`` (the network converging in neural time, the thesis's Figure 3.2) and
``table.txt`` (the thesis's Tables 3.5, 3.7 and 4.11 beside ours, also printed).
No timing is ever asserted in the tests; the targets are reported.
"""

from .common import (BLAS_ENV, CONTROLLER_CASES, FAMILIES, BenchConfig,
                     limit_blas_threads, machine_info)
from .e4_2 import e4_2_fmus
from .qp import Stream, record_stream, replay_stream
from .run import measure, run_bench
from .tables import TARGETS, format_tables

__all__ = ["BenchConfig", "run_bench", "measure", "format_tables", "machine_info",
           "limit_blas_threads", "BLAS_ENV", "TARGETS", "CONTROLLER_CASES", "FAMILIES",
           "e4_2_fmus", "Stream", "record_stream", "replay_stream"]
