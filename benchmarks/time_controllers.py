"""Per-step timing of the controllers (not a test). See docs/controllers.md.

    python benchmarks/time_controllers.py [--steps 300] [--preset E4] [--threads 1]

Closed loop with true-state feedback (plant: RK4 with 4 substeps, no noise), the
Chapter 4 cosine reference, LOE fault G5 = diag(0.25, 0.5, 0.75) from k = 50 in the
plant and as gamma_hat (an E4.2-like run). Reports the controller's own solve_time
(median, p95, max) and optimiser iterations per step. Set the BLAS thread count before
numpy is imported (--threads), because multi-threaded OpenBLAS on tiny matrices is
slower and very sensitive to other load on the machine.
"""

from __future__ import annotations

import argparse
import os
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--preset", default="E4", choices=("E3.1", "E4"))
    ap.add_argument("--threads", type=int, default=0,
                    help="BLAS threads (0 = library default)")
    ap.add_argument("--only", default="", help="comma list of mpc-rnn,mpc-osqp,nmpc,lmpc")
    args = ap.parse_args()
    if args.threads:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = str(args.threads)

    import numpy as np

    from auvftc import dynamics
    from auvftc.controllers import (MPCNPL, NMPC, LinearMPC, LMPCSettings, MPCSettings,
                                    NMPCSettings)
    from auvftc.vehicle import load_vehicle

    p = load_vehicle("thesis_code")
    fault = np.array([0.25, 0.5, 0.75])
    gamma_at = (lambda k: np.ones(3) if k < 50 else fault) if args.preset == "E4" else \
        (lambda k: np.ones(3))
    cases = {
        "mpc-rnn": lambda: MPCNPL(p, MPCSettings.preset(args.preset, qp_backend="rnn")),
        "mpc-osqp": lambda: MPCNPL(p, MPCSettings.preset(args.preset, qp_backend="osqp")),
        "nmpc": lambda: NMPC(p, NMPCSettings.preset(args.preset)),
        "lmpc": lambda: LinearMPC(p, LMPCSettings.preset(args.preset)),
    }
    only = [c for c in args.only.split(",") if c] or list(cases)
    print(f"preset {args.preset}, {args.steps} steps, BLAS threads "
          f"{os.environ.get('OPENBLAS_NUM_THREADS', 'default')}, python {sys.version.split()[0]}, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'controller':10s} {'median ms':>10s} {'p95 ms':>8s} {'max ms':>8s} "
          f"{'iter med':>9s} {'iter p95':>9s} {'iter max':>9s}  statuses")
    for name in only:
        ctrl = cases[name]()
        x = np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0])
        times, iters, statuses = [], [], {}
        for k in range(args.steps):
            g = gamma_at(k)
            out = ctrl.step(x, g, 0.2 * k)
            times.append(out.solve_time)
            iters.append(out.iterations)
            statuses[out.status] = statuses.get(out.status, 0) + 1
            x = dynamics.integrate(p, x, out.tau_cmd, 0.2, gamma=g, substeps=4)
        t = np.array(times[1:]) * 1e3          # first step includes one-time setup
        it = np.array(iters)
        print(f"{name:10s} {np.median(t):10.3f} {np.percentile(t, 95):8.3f} {t.max():8.3f} "
              f"{np.median(it):9.0f} {np.percentile(it, 95):9.0f} {it.max():9d}  {statuses}")


if __name__ == "__main__":
    main()
