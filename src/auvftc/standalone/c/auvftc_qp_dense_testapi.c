/* Test-only entry points of the dense QP solvers (tests/test_standalone_qp.py): flat
 * arrays and settings vectors, so that ctypes can call auvftc_qp_dense.c without
 * mirroring its structs. Not part of the FMU (mpcrnn_core.c calls the solvers directly).
 */
#include "auvftc_qp_dense.h"

#include <stdlib.h>

/* daqp settings vector: primal_tol, dual_tol, iter_limit; NULL: the defaults. Returns
 * the status, or -1 if the workspace cannot be had. */
int auvftc_qp_test_daqp(int n, int m, const double *H, const double *f, const double *E,
                        const double *lower, const double *upper, const double *z_warm,
                        const double *set, double *x, double *z, int *iterations)
{
    auvftc_daqp_settings s;
    double *work;
    int rc;
    auvftc_daqp_defaults(&s);
    if (set != NULL) {
        s.primal_tol = set[0];
        s.dual_tol = set[1];
        s.iter_limit = (int)set[2];
    }
    work = (double *)calloc(auvftc_daqp_work_size(n, m), sizeof(double));
    if (work == NULL) return -1;
    rc = auvftc_daqp_solve(n, m, H, f, E, lower, upper, z_warm, &s, work, x, z, iterations);
    free(work);
    return rc;
}

/* osqp settings vector (NULL: the defaults): rho, sigma, alpha, eps_abs, eps_rel,
 * eps_prim_inf, eps_dual_inf, delta, adaptive_rho_tolerance, max_iter, scaling,
 * adaptive_rho, adaptive_rho_interval, check_termination, check_dualgap, polishing,
 * polish_refine_iter, warm_starting, kkt_check. info (3): polished (status_polish),
 * kkt (of the backend; NaN if none), and rho: in, the rho to start from (<= 0: the
 * setting's), out, the last adapted one. backend != 0: OSQPSolver.solve's logic
 * (auvftc_osqp_backend), else one raw auvftc_osqp_solve. */
int auvftc_qp_test_osqp(int n, int m, const double *H, const double *f, const double *E,
                        const double *lower, const double *upper, const double *x_warm,
                        const double *z_warm, const double *set, int backend, double *x,
                        double *z, int *iterations, double *info)
{
    auvftc_osqp_settings s;
    double *work;
    int rc, pol = 0;
    double kkt = 0.0;
    auvftc_osqp_defaults(&s);
    if (set != NULL) {
        s.rho = set[0];
        s.sigma = set[1];
        s.alpha = set[2];
        s.eps_abs = set[3];
        s.eps_rel = set[4];
        s.eps_prim_inf = set[5];
        s.eps_dual_inf = set[6];
        s.delta = set[7];
        s.adaptive_rho_tolerance = set[8];
        s.max_iter = (int)set[9];
        s.scaling = (int)set[10];
        s.adaptive_rho = (int)set[11];
        s.adaptive_rho_interval = (int)set[12];
        s.check_termination = (int)set[13];
        s.check_dualgap = (int)set[14];
        s.polishing = (int)set[15];
        s.polish_refine_iter = (int)set[16];
        s.warm_starting = (int)set[17];
        s.kkt_check = set[18];
    }
    work = (double *)calloc(auvftc_osqp_work_size(n, m), sizeof(double));
    if (work == NULL) return -1;
    if (backend)
        rc = auvftc_osqp_backend(n, m, H, f, E, lower, upper, x_warm, z_warm, &s, &info[2],
                                 work, x, z, iterations, &pol, &kkt);
    else
        rc = auvftc_osqp_solve(n, m, H, f, E, lower, upper, x_warm, z_warm, &s, &info[2],
                               work, x, z, iterations, &pol);
    info[0] = pol;
    info[1] = kkt;
    free(work);
    return rc;
}

double auvftc_qp_test_kkt_rel(int n, int m, const double *H, const double *f, const double *E,
                              const double *lower, const double *upper, const double *x,
                              const double *z)
{
    return auvftc_qp_kkt_rel(n, m, H, f, E, lower, upper, x, z);
}
