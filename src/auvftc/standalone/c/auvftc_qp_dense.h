/* Dense solvers for the small strictly convex QPs of the standalone MPCRNN FMU: the C forms
 * of qp_backend = "daqp" and "osqp" (src/auvftc/qp/daqp_backend.py, osqp_backend.py).
 *
 *   min 1/2 x'Hx + f'x   s.t.   lower <= E x <= upper          (docs/spec.md §5, thesis
 *                                                                eq. 3.11)
 *
 * H (n x n, row-major) symmetric positive definite, E (m x n, row-major), bounds possibly
 * infinite (lower < +inf, upper > -inf, lower <= upper), n <= AUVFTC_QP_N_MAX, m <=
 * AUVFTC_QP_M_MAX. The multiplier is returned in the network's convention z (H x + f =
 * E' z, thesis eq. 3.12): z_i > 0 where the lower bound is active, z_i < 0 at the upper.
 *
 *   auvftc_daqp_solve: a dual active-set method (the primal active-set method applied to
 *     the dual QP, as DAQP: Arnstroem, Bemporad, Axehill 2022, "A dual active-set solver
 *     for embedded quadratic programming using recursive LDL' updates"), written here
 *     from the published algorithm: range-space form with H = L L', the working set's
 *     Schur matrix factored afresh at each iteration, the final KKT system refined.
 *   auvftc_osqp_solve: OSQP's ADMM (Stellato et al. 2020, Algorithm 1) with Ruiz
 *     scaling, the rho vector, adaptive rho, the termination and primal infeasibility
 *     tests and solution polishing with iterative refinement; the linear systems are
 *     dense Cholesky factorisations of their reduced (SPD) forms.
 *   auvftc_osqp_backend: OSQPSolver.solve's logic around it (the KKT check of a "solved"
 *     answer and the unpolished re-solve).
 *
 * No allocation, no global state: the caller passes a workspace of *_work_size(n, m)
 * doubles. Status codes are the QPResult statuses in the order of rnn_fast.c.
 */
#ifndef AUVFTC_QP_DENSE_H
#define AUVFTC_QP_DENSE_H

#include <stddef.h>

#define AUVFTC_QP_N_MAX 60    /* MPCRNN_ND_MAX */
#define AUVFTC_QP_M_MAX 320   /* MPCRNN_ROWS_MAX */

enum { AUVFTC_QP_SOLVED = 0, AUVFTC_QP_MAX_ITER = 1, AUVFTC_QP_INFEASIBLE = 2,
       AUVFTC_QP_NUMERICAL = 3 };

/* DAQPSolver's settings that have a C form (daqp.solve's names; max_iter is iter_limit) */
typedef struct {
    double primal_tol;   /* largest accepted row violation (DAQPSolver default 1e-10) */
    double dual_tol;     /* a working-set multiplier of the wrong sign beyond this is
                            removed (DAQP's default 1e-12) */
    int iter_limit;      /* working-set changes (DAQPSolver default 1000) */
} auvftc_daqp_settings;

void auvftc_daqp_defaults(auvftc_daqp_settings *s);
size_t auvftc_daqp_work_size(int n, int m);

/* z_warm (m, may be NULL): its nonzero entries seed the working set (z_i > 0: lower bound,
 * z_i < 0: upper; DAQP's dual_start = -z). Outputs x (n), z (m), *iterations. Returns
 * AUVFTC_QP_SOLVED, _MAX_ITER, _INFEASIBLE or _NUMERICAL (H not positive definite, or a
 * non-finite answer). */
int auvftc_daqp_solve(int n, int m, const double *H, const double *f, const double *E,
                      const double *lower, const double *upper, const double *z_warm,
                      const auvftc_daqp_settings *s, double *work, double *x, double *z,
                      int *iterations);

/* OSQPSolver's settings that have a C form (OSQP's names and its defaults, except those
 * OSQPSolver.DEFAULTS overrides) */
typedef struct {
    double rho, sigma, alpha;          /* 0.1, 1e-6, 1.6 */
    double eps_abs, eps_rel;           /* 1e-10, 1e-10 (OSQPSolver) */
    double eps_prim_inf, eps_dual_inf; /* 1e-4, 1e-4 */
    double delta;                      /* polishing regularisation, 1e-6 */
    double adaptive_rho_tolerance;     /* 5 */
    int max_iter;                      /* 100000 (OSQPSolver) */
    int scaling;                       /* Ruiz iterations, 10 */
    int adaptive_rho;                  /* bool, 1 */
    int adaptive_rho_interval;         /* iterations between rho updates, 50 */
    int check_termination;             /* iterations between termination checks, 25 */
    int check_dualgap;                 /* bool, 1 */
    int polishing;                     /* bool, 1 (OSQPSolver) */
    int polish_refine_iter;            /* 20 (OSQPSolver) */
    int warm_starting;                 /* bool, 1 */
    double kkt_check;                  /* OSQPSolver's check, 1e-6; <= 0: off */
} auvftc_osqp_settings;

void auvftc_osqp_defaults(auvftc_osqp_settings *s);
size_t auvftc_osqp_work_size(int n, int m);

/* One OSQP solve. x_warm (n) / z_warm (m) may be NULL (zeros). rho_io (may be NULL: start
 * from s->rho): in, the step size to start from (<= 0: s->rho); out, the last one adaptive
 * rho chose. OSQP keeps the adapted rho in its workspace, which OSQPSolver reuses for the
 * next QP of the same shape, so a caller that mirrors it passes the previous solve's.
 * Outputs x (n), z (m) = -y, *iterations (ADMM iterations), *polished (OSQP's
 * status_polish: 1 accepted, -1 rejected, 2 no active row guessed (nothing polished), 0 not
 * run).
 * Returns a status code. */
int auvftc_osqp_solve(int n, int m, const double *H, const double *f, const double *E,
                      const double *lower, const double *upper, const double *x_warm,
                      const double *z_warm, const auvftc_osqp_settings *s, double *rho_io,
                      double *work, double *x, double *z, int *iterations, int *polished);

/* OSQPSolver.solve: auvftc_osqp_solve, then the KKT check of a "solved" answer (if
 * kkt_check > 0): above it a polished answer is replaced by an unpolished re-solve from
 * the same warm start (iterations added), and a "solved" answer that still fails is
 * _NUMERICAL; a non-finite x is replaced by x_warm (or zeros), a non-finite z by zeros.
 * *polished: of the solve whose answer is returned; *kkt: the relative KKT residual checked
 * (NaN if none). */
int auvftc_osqp_backend(int n, int m, const double *H, const double *f, const double *E,
                        const double *lower, const double *upper, const double *x_warm,
                        const double *z_warm, const auvftc_osqp_settings *s, double *rho_io,
                        double *work, double *x, double *z, int *iterations, int *polished,
                        double *kkt);

/* QP.kkt_residual_rel (src/auvftc/qp/problem.py): the relative KKT residual of (x, z),
 * dimensionless; n <= AUVFTC_QP_N_MAX */
double auvftc_qp_kkt_rel(int n, int m, const double *H, const double *f, const double *E,
                         const double *lower, const double *upper, const double *x,
                         const double *z);

#endif /* AUVFTC_QP_DENSE_H */
