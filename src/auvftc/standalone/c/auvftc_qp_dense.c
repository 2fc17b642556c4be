/* Dense QP solvers of the standalone MPCRNN FMU (auvftc_qp_dense.h): qp_backend "daqp"
 * and "osqp" in C. The QP is the one of docs/spec.md §5 (thesis eq. 3.11); the multiplier
 * is returned as z with H x + f = E' z (thesis eq. 3.12, the network's convention).
 * Pure C11, libm only; every array is a slice of the caller's workspace or of a local of
 * fixed capacity (AUVFTC_QP_N_MAX, AUVFTC_QP_M_MAX).
 */
#include "auvftc_qp_dense.h"

#include <math.h>
#include <string.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* the same arithmetic with zig cc as with gcc -std=c11 */
#endif

/* ---- small dense linear algebra (row-major) ------------------------------------------- */

static double qpd_dot(const double *a, const double *b, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}

static double qpd_norm_inf(const double *a, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; i++) s = fmax(s, fabs(a[i]));
    return s;
}

/* In place: A (k x k, lower triangle read) = L L', L in the lower triangle. Fails (returns
 * -1) if a pivot d_j <= rel * A_jj (rel = 0: not positive definite; rel > 0: the row is
 * numerically dependent on the rows before it, the Schur complement being ~0). */
static int qpd_cholesky(double *A, int k, double rel)
{
    int i, j, l;
    for (j = 0; j < k; j++) {
        double d = A[j * k + j];
        const double a_jj = d;
        for (l = 0; l < j; l++) d -= A[j * k + l] * A[j * k + l];
        if (!(d > rel * a_jj) || !(d > 0.0)) return -1;
        d = sqrt(d);
        A[j * k + j] = d;
        for (i = j + 1; i < k; i++) {
            double s = A[i * k + j];
            for (l = 0; l < j; l++) s -= A[i * k + l] * A[j * k + l];
            A[i * k + j] = s / d;
        }
    }
    return 0;
}

static void qpd_solve_lower(const double *L, int k, double *b)   /* b <- L^-1 b */
{
    int i, l;
    for (i = 0; i < k; i++) {
        double s = b[i];
        for (l = 0; l < i; l++) s -= L[i * k + l] * b[l];
        b[i] = s / L[i * k + i];
    }
}

static void qpd_solve_upper(const double *L, int k, double *b)   /* b <- L'^-1 b */
{
    int i, l;
    for (i = k - 1; i >= 0; i--) {
        double s = b[i];
        for (l = i + 1; l < k; l++) s -= L[l * k + i] * b[l];
        b[i] = s / L[i * k + i];
    }
}

static void qpd_chol_solve(const double *L, int k, double *b)    /* b <- (L L')^-1 b */
{
    qpd_solve_lower(L, k, b);
    qpd_solve_upper(L, k, b);
}

/* ---- QP.kkt_residual_rel -------------------------------------------------------------- */

double auvftc_qp_kkt_rel(int n, int m, const double *H, const double *f, const double *E,
                         const double *lower, const double *upper, const double *x,
                         const double *z)
{
    double hx[AUVFTC_QP_N_MAX] = {0.0}, etz[AUVFTC_QP_N_MAX] = {0.0};
    double stat = 0.0, hxn, fn, etzn, sn = 0.0, zn, prim = 0.0, gap = 0.0, dinf = 0.0;
    int i, j;
    if (n < 1 || n > AUVFTC_QP_N_MAX || m < 0) return NAN;
    for (j = 0; j < n; j++) {
        hx[j] = qpd_dot(H + (size_t)j * n, x, n);
        etz[j] = 0.0;
    }
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) etz[j] += E[(size_t)i * n + j] * z[i];
    for (j = 0; j < n; j++) stat = fmax(stat, fabs(hx[j] + f[j] - etz[j]));
    hxn = qpd_norm_inf(hx, n);
    fn = qpd_norm_inf(f, n);
    etzn = qpd_norm_inf(etz, n);
    zn = qpd_norm_inf(z, m);
    for (i = 0; i < m; i++) {
        const double s = qpd_dot(E + (size_t)i * n, x, n);
        const double bound = z[i] > 0 ? lower[i] : (z[i] < 0 ? upper[i] : 0.0);
        sn = fmax(sn, fabs(s));
        prim = fmax(prim, fmax(lower[i] - s, s - upper[i]));
        if (isfinite(bound)) {
            if (z[i] != 0.0) gap = fmax(gap, fabs(z[i]) * fabs(s - bound));
        } else {
            dinf = fmax(dinf, fabs(z[i]));   /* a multiplier of an infinite bound */
        }
    }
    {
        const double ssc = 1.0 + sn, zsc = 1.0 + zn;
        double r = stat / (1.0 + fmax(fmax(hxn, fn), etzn));
        r = fmax(r, prim / ssc);
        r = fmax(r, gap / (ssc * zsc));
        return fmax(r, dinf / zsc);
    }
}

/* ---- the dual active-set method ("daqp") ---------------------------------------------- *
 *
 * With H = L L', v_i = L^-1 E_i' and w = L' x the QP's dual is
 *   max_z  -1/2 ||w_u + V' z||^2 + ...,  w_u = -L^-1 f,  sign constraints on z,
 * and for a working set W (rows held at one bound b_i, side +1 lower / -1 upper / 0 an
 * equality row) its optimum solves M_WW z_W = b_W - V_W w_u, M = V V' (= E H^-1 E'), with
 * w = w_u + V_W' z_W. The primal active-set method on this dual (Arnstroem et al. 2022,
 * Algorithm 1): a working-set multiplier of the wrong sign -> step from the current
 * (dual-feasible) z towards the optimum until one reaches zero, remove it; else the most
 * violated row (> primal_tol) is added; a row dependent on W (zero Schur complement) gives
 * a ray of the dual along which it is unbounded (primal infeasible) unless a multiplier
 * reaches zero first (that row is exchanged for the new one). */

/* Schur pivot (relative to M_jj) below which a row counts as dependent on the working set */
#define DAQP_SING_REL 1e-12
/* components of a dual ray below this (relative to its largest) are rounding: zero */
#define DAQP_RAY_ZERO 1e-12
/* rounds of iterative refinement of the final KKT system */
#define DAQP_REFINE 2

void auvftc_daqp_defaults(auvftc_daqp_settings *s)
{
    s->primal_tol = 1e-10;   /* DAQPSolver.DEFAULTS */
    s->dual_tol = 1e-12;     /* DAQP's */
    s->iter_limit = 1000;    /* DAQPSolver.DEFAULTS */
}

size_t auvftc_daqp_work_size(int n, int m)
{
    return 3 * (size_t)n * n + (size_t)m * n + 8 * (size_t)n;
}

typedef struct {
    int n, m, k;
    const double *V, *lo, *hi;
    double *Mc;                     /* factor of M_WW (k x k) */
    int row[AUVFTC_QP_N_MAX];       /* rows of W */
    int side[AUVFTC_QP_N_MAX];      /* +1 lower, -1 upper, 0 equality */
    double zc[AUVFTC_QP_N_MAX];     /* current multipliers of W */
    signed char in_w[AUVFTC_QP_M_MAX];
} qpd_daqp_ws;

static double qpd_bound_of(const qpd_daqp_ws *d, int i)
{
    return d->side[i] < 0 ? d->hi[d->row[i]] : d->lo[d->row[i]];
}

/* factor M_WW of the first k rows of W into Mc; -1 if one is dependent */
static int qpd_factor_w(qpd_daqp_ws *d, int k)
{
    int i, j;
    for (i = 0; i < k; i++)
        for (j = 0; j <= i; j++)
            d->Mc[i * k + j] = qpd_dot(d->V + (size_t)d->row[i] * d->n,
                                   d->V + (size_t)d->row[j] * d->n, d->n);
    return qpd_cholesky(d->Mc, k, DAQP_SING_REL);
}

/* append row r at side sd (multiplier value zv) if it is independent of W */
static int qpd_try_add(qpd_daqp_ws *d, int r, int sd, double zv)
{
    if (d->k >= d->n) return -1;
    d->row[d->k] = r;
    d->side[d->k] = sd;
    if (qpd_factor_w(d, d->k + 1) != 0) return -1;
    d->zc[d->k] = zv;
    d->in_w[r] = 1;
    d->k++;
    return 0;
}

static void qpd_remove_w(qpd_daqp_ws *d, int i)
{
    int j;
    d->in_w[d->row[i]] = 0;
    for (j = i; j + 1 < d->k; j++) {
        d->row[j] = d->row[j + 1];
        d->side[j] = d->side[j + 1];
        d->zc[j] = d->zc[j + 1];
    }
    d->k--;
}

/* x = L'^-1 (w_u + V_W' z_W) */
static void qpd_x_of(const qpd_daqp_ws *d, const double *L, const double *wu, double *w, double *x)
{
    const int n = d->n;
    int i, j;
    memcpy(w, wu, (size_t)n * sizeof(double));
    for (i = 0; i < d->k; i++) {
        const double *vi = d->V + (size_t)d->row[i] * n;
        for (j = 0; j < n; j++) w[j] += vi[j] * d->zc[i];
    }
    memcpy(x, w, (size_t)n * sizeof(double));
    qpd_solve_upper(L, n, x);
}

/* iterative refinement of the working set's KKT system in the original data (the Schur
 * matrix E_W H^-1 E_W' squares the conditioning; near-dependent rows would otherwise leave
 * errors above primal_tol): r1 = E_W' z_W - H x - f, r2 = b_W - E_W x;
 * dz = M_WW^-1 (r2 - V_W L^-1 r1), dx = L'^-1 (L^-1 r1 + V_W' dz). Mw: M_WW's factor. */
static void qpd_daqp_refine(qpd_daqp_ws *d, const double *L, const double *H, const double *f,
                        const double *E, const double *Mw, double *x, double *g, double *dz,
                        double *r1)
{
    const int n = d->n, k = d->k;
    int round, i, j;
    for (round = 0; round < DAQP_REFINE; round++) {
        for (j = 0; j < n; j++) r1[j] = -f[j] - qpd_dot(H + (size_t)j * n, x, n);
        for (i = 0; i < k; i++) {
            const double *ei = E + (size_t)d->row[i] * n;
            for (j = 0; j < n; j++) r1[j] += ei[j] * d->zc[i];
        }
        memcpy(g, r1, (size_t)n * sizeof(double));
        qpd_solve_lower(L, n, g);
        for (i = 0; i < k; i++)
            dz[i] = qpd_bound_of(d, i) - qpd_dot(E + (size_t)d->row[i] * n, x, n) -
                    qpd_dot(d->V + (size_t)d->row[i] * n, g, n);
        qpd_chol_solve(Mw, k, dz);
        for (i = 0; i < k; i++) {
            const double *vi = d->V + (size_t)d->row[i] * n;
            for (j = 0; j < n; j++) g[j] += vi[j] * dz[i];
        }
        qpd_solve_upper(L, n, g);
        for (j = 0; j < n; j++) x[j] += g[j];
        for (i = 0; i < k; i++) d->zc[i] += dz[i];
    }
}

int auvftc_daqp_solve(int n, int m, const double *H, const double *f, const double *E,
                      const double *lower, const double *upper, const double *z_warm,
                      const auvftc_daqp_settings *s, double *work, double *x, double *z,
                      int *iterations)
{
    double *L = work, *V = L + (size_t)n * n, *Mc = V + (size_t)m * n;
    double *Mw = Mc + (size_t)n * n;           /* the Schur matrix's copy for solves */
    double *wu = Mw + (size_t)n * n, *w = wu + n, *zs = w + n, *rhs = zs + n, *a = rhs + n;
    double *g = a + n, *dz = g + n, *r1 = dz + n;
    qpd_daqp_ws d;
    int i, j, it = 0, status = AUVFTC_QP_MAX_ITER;
    *iterations = 0;
    for (j = 0; j < n; j++) x[j] = 0.0;
    for (i = 0; i < m; i++) z[i] = 0.0;
    if (n < 1 || n > AUVFTC_QP_N_MAX || m < 0 || m > AUVFTC_QP_M_MAX) return AUVFTC_QP_NUMERICAL;
    memcpy(L, H, (size_t)n * n * sizeof(double));
    if (qpd_cholesky(L, n, 0.0) != 0) return AUVFTC_QP_NUMERICAL;   /* DAQP: non-convex */
    for (i = 0; i < m; i++) {
        memcpy(V + (size_t)i * n, E + (size_t)i * n, (size_t)n * sizeof(double));
        qpd_solve_lower(L, n, V + (size_t)i * n);
    }
    for (j = 0; j < n; j++) wu[j] = -f[j];
    qpd_solve_lower(L, n, wu);
    memset(&d, 0, sizeof d);
    d.n = n;
    d.m = m;
    d.V = V;
    d.lo = lower;
    d.hi = upper;
    d.Mc = Mc;
    /* the initial working set: the equality rows, then the warm start's active rows */
    for (i = 0; i < m; i++)
        if (lower[i] == upper[i]) qpd_try_add(&d, i, 0, 0.0);
    if (z_warm != NULL)
        for (i = 0; i < m; i++) {
            if (d.in_w[i]) continue;
            if (z_warm[i] > 0 && isfinite(lower[i])) qpd_try_add(&d, i, 1, 0.0);
            else if (z_warm[i] < 0 && isfinite(upper[i])) qpd_try_add(&d, i, -1, 0.0);
        }
    for (;;) {
        const int k = d.k;
        int jb = -1, sd = 0;
        double alpha = INFINITY, best;
        if (qpd_factor_w(&d, k) != 0) {        /* cannot happen: W is kept independent */
            status = AUVFTC_QP_NUMERICAL;
            break;
        }
        memcpy(Mw, Mc, (size_t)k * k * sizeof(double));
        for (i = 0; i < k; i++)
            zs[i] = qpd_bound_of(&d, i) - qpd_dot(V + (size_t)d.row[i] * n, wu, n);
        qpd_chol_solve(Mw, k, zs);
        /* a multiplier of the wrong sign: step towards zs until the first reaches zero */
        for (i = 0; i < k; i++)
            if (d.side[i] != 0 && d.side[i] * zs[i] < -s->dual_tol) {
                const double cur = d.side[i] * d.zc[i], tgt = d.side[i] * zs[i];
                const double t = cur / (cur - tgt);
                if (t < alpha) {
                    alpha = t;
                    jb = i;
                }
            }
        if (it >= s->iter_limit) break;
        if (jb >= 0) {
            for (i = 0; i < k; i++) d.zc[i] += alpha * (zs[i] - d.zc[i]);
            qpd_remove_w(&d, jb);
            it++;
            continue;
        }
        for (i = 0; i < k; i++) d.zc[i] = zs[i];
        qpd_x_of(&d, L, wu, w, x);
        qpd_daqp_refine(&d, L, H, f, E, Mw, x, g, dz, r1);
        /* the most violated row outside W */
        best = s->primal_tol;
        jb = -1;
        for (i = 0; i < m; i++) {
            double si;
            if (d.in_w[i]) continue;
            si = qpd_dot(E + (size_t)i * n, x, n);
            if (lower[i] - si > best) {
                best = lower[i] - si;
                jb = i;
                sd = 1;
            }
            if (si - upper[i] > best) {
                best = si - upper[i];
                jb = i;
                sd = -1;
            }
        }
        if (jb < 0) {
            status = AUVFTC_QP_SOLVED;
            break;
        }
        it++;
        {
            const double *vj = V + (size_t)jb * n;
            const double mjj = qpd_dot(vj, vj, n);
            double schur = mjj;
            for (i = 0; i < k; i++) a[i] = qpd_dot(V + (size_t)d.row[i] * n, vj, n);
            memcpy(rhs, a, (size_t)k * sizeof(double));
            qpd_chol_solve(Mw, k, a);
            schur -= qpd_dot(rhs, a, k);
            if (k < n && schur > DAQP_SING_REL * mjj && qpd_try_add(&d, jb, sd, 0.0) == 0)
                continue;
            /* dependent: the dual ray p (p_j = sd, p_W = -sd a) until a multiplier of W
             * reaches zero; none: the dual is unbounded, the QP primal infeasible */
            alpha = INFINITY;
            {
                int ib = -1;
                double pmax = 0.0;
                for (i = 0; i < k; i++) pmax = fmax(pmax, fabs(a[i]));
                for (i = 0; i < k; i++) {
                    /* a rounding-size component is 0: exchanging its row would leave W
                     * dependent */
                    const double p = fabs(a[i]) > DAQP_RAY_ZERO * pmax ? -sd * a[i] : 0.0;
                    if (d.side[i] != 0 && d.side[i] * p < 0) {
                        const double t = d.side[i] * d.zc[i] / (-d.side[i] * p);
                        if (t < alpha) {
                            alpha = t;
                            ib = i;
                        }
                    }
                }
                if (ib < 0) {
                    status = AUVFTC_QP_INFEASIBLE;
                    break;
                }
                for (i = 0; i < k; i++)
                    if (fabs(a[i]) > DAQP_RAY_ZERO * pmax) d.zc[i] += alpha * (-sd * a[i]);
                qpd_remove_w(&d, ib);
                d.row[d.k] = jb;        /* independent of the rest now (theory); */
                d.side[d.k] = sd;       /* factor_w at the top checks it */
                d.zc[d.k] = alpha * sd;
                d.in_w[jb] = 1;
                d.k++;
            }
        }
    }
    *iterations = it;
    /* solved: x and z_W are the refined ones of the last iteration; else x from z_W */
    if (status != AUVFTC_QP_SOLVED) qpd_x_of(&d, L, wu, w, x);
    for (i = 0; i < d.k; i++) z[d.row[i]] = d.zc[i];
    for (j = 0; j < n; j++)
        if (!isfinite(x[j])) status = AUVFTC_QP_NUMERICAL;
    for (i = 0; i < m; i++)
        if (!isfinite(z[i])) status = AUVFTC_QP_NUMERICAL;
    return status;
}

/* ---- OSQP's ADMM ("osqp") ------------------------------------------------------------- *
 *
 * Stellato et al. 2020, Algorithm 1, on the Ruiz-scaled data (P = c D H D, q = c D f,
 * A = S E D, bounds S l, S u), y the multiplier of OSQP (z = -y here):
 *   (P + sigma I + A' R A) xt = sigma x - q + A' (R z_k - y)        (reduced KKT, Cholesky)
 *   zt = A xt;  x = alpha xt + (1 - alpha) x;  v = alpha zt + (1 - alpha) z_k + R^-1 y
 *   z = Pi_[l,u](v);  y = R (v - z)
 * R = diag(rho_i): rho for inequality rows, 1e3 rho for equality rows, 1e-6 for rows free
 * on both sides. Termination (every check_termination iterations) on the unscaled primal
 * and dual residuals (eps_abs + eps_rel * the size of their terms) and the duality gap;
 * primal infeasibility from the certificate dy = y_k - y_{k-1}; rho adapted every
 * adaptive_rho_interval iterations to sqrt of the ratio of the normalised residuals (the
 * KKT matrix refactored). Polishing: the active set guessed from (z, y), the reduced KKT
 * system [P + delta I, A_a'; A_a, -delta I] solved and refined polish_refine_iter times
 * against the unregularised one; kept if its residuals are smaller (OSQP's rule). */

#define OSQP_INF 1e30          /* OSQP_INFTY: bounds are clipped to +-1e30 as OSQPSolver does */
#define OSQP_INF_TEST 1e26     /* OSQP_INFTY * MIN_SCALING: beyond it a scaled bound is absent */
#define OSQP_MIN_SCALING 1e-4
#define OSQP_MAX_SCALING 1e4
#define OSQP_RHO_MIN 1e-6
#define OSQP_RHO_MAX 1e6
#define OSQP_RHO_EQ 1e3        /* RHO_EQ_OVER_RHO_INEQ */
#define OSQP_RHO_TOL 1e-4      /* u - l below it: an equality row */
#define OSQP_DIV_TOL 1e-30

void auvftc_osqp_defaults(auvftc_osqp_settings *s)
{
    s->rho = 0.1;
    s->sigma = 1e-6;
    s->alpha = 1.6;
    s->eps_abs = 1e-10;           /* OSQPSolver.DEFAULTS */
    s->eps_rel = 1e-10;
    s->eps_prim_inf = 1e-4;
    s->eps_dual_inf = 1e-4;
    s->delta = 1e-6;
    s->adaptive_rho_tolerance = 5.0;
    s->max_iter = 100000;         /* OSQPSolver.DEFAULTS */
    s->scaling = 10;
    s->adaptive_rho = 1;
    s->adaptive_rho_interval = 50;
    s->check_termination = 25;
    s->check_dualgap = 1;
    s->polishing = 1;             /* OSQPSolver.DEFAULTS */
    s->polish_refine_iter = 20;   /* OSQPSolver.DEFAULTS */
    s->warm_starting = 1;
    s->kkt_check = 1e-6;          /* OSQPSolver's kkt_check */
}

size_t auvftc_osqp_work_size(int n, int m)
{
    return 3 * (size_t)n * n + (size_t)m * n + 16 * (size_t)n + 16 * (size_t)m;
}

typedef struct {
    int n, m;
    double *P, *A, *K, *q, *l, *u, *D, *S, *rho;
    double c;
    double *x, *z, *y, *xt, *zt, *xp, *zp, *yp, *tn1, *tn2, *tn3, *tm1, *tm2;
} qpd_osqp_ws;

static double qpd_limit_scaling(double v)
{
    return v < OSQP_MIN_SCALING ? 1.0 : (v > OSQP_MAX_SCALING ? OSQP_MAX_SCALING : v);
}

/* Ruiz equilibration of [P A'; A 0] and the cost scaling (OSQP's scale_data) */
static void qpd_osqp_scale(qpd_osqp_ws *w, int iters)
{
    const int n = w->n, m = w->m;
    double *dt = w->tn1, *st = w->tm1;
    int it, i, j;
    for (j = 0; j < n; j++) w->D[j] = 1.0;
    for (i = 0; i < m; i++) w->S[i] = 1.0;
    w->c = 1.0;
    for (it = 0; it < iters; it++) {
        double cm = 0.0, ct;
        for (j = 0; j < n; j++) {
            double nj = 0.0;
            for (i = 0; i < n; i++) nj = fmax(nj, fabs(w->P[i * n + j]));
            for (i = 0; i < m; i++) nj = fmax(nj, fabs(w->A[(size_t)i * n + j]));
            dt[j] = 1.0 / sqrt(qpd_limit_scaling(nj));
        }
        for (i = 0; i < m; i++)
            st[i] = 1.0 / sqrt(qpd_limit_scaling(qpd_norm_inf(w->A + (size_t)i * n, n)));
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) w->P[i * n + j] *= dt[i] * dt[j];
        for (i = 0; i < m; i++)
            for (j = 0; j < n; j++) w->A[(size_t)i * n + j] *= st[i] * dt[j];
        for (j = 0; j < n; j++) {
            w->q[j] *= dt[j];
            w->D[j] *= dt[j];
        }
        for (i = 0; i < m; i++) w->S[i] *= st[i];
        for (j = 0; j < n; j++) {
            double nj = 0.0;
            for (i = 0; i < n; i++) nj = fmax(nj, fabs(w->P[i * n + j]));
            cm += nj;
        }
        cm = qpd_limit_scaling(cm / n);
        ct = qpd_limit_scaling(fmax(cm, qpd_limit_scaling(qpd_norm_inf(w->q, n))));
        ct = 1.0 / ct;
        for (i = 0; i < n * n; i++) w->P[i] *= ct;
        for (j = 0; j < n; j++) w->q[j] *= ct;
        w->c *= ct;
    }
}

static void qpd_osqp_rho_vec(qpd_osqp_ws *w, double rho)
{
    int i;
    for (i = 0; i < w->m; i++) {
        if (w->l[i] < -OSQP_INF_TEST && w->u[i] > OSQP_INF_TEST) w->rho[i] = OSQP_RHO_MIN;
        else if (w->u[i] - w->l[i] < OSQP_RHO_TOL) w->rho[i] = OSQP_RHO_EQ * rho;
        else w->rho[i] = rho;
    }
}

/* K = P + sigma I + A' R A, factored */
static int qpd_osqp_factor(qpd_osqp_ws *w, double sigma)
{
    const int n = w->n, m = w->m;
    int i, j, r;
    for (i = 0; i < n; i++)
        for (j = 0; j <= i; j++) {
            double s = w->P[i * n + j] + (i == j ? sigma : 0.0);
            for (r = 0; r < m; r++)
                s += w->A[(size_t)r * n + i] * w->rho[r] * w->A[(size_t)r * n + j];
            w->K[i * n + j] = s;
        }
    return qpd_cholesky(w->K, n, 0.0);
}

static void qpd_mat_vec(const double *A, int rows, int cols, const double *x, double *y)
{
    int i;
    for (i = 0; i < rows; i++) y[i] = qpd_dot(A + (size_t)i * cols, x, cols);
}

static void qpd_mat_tvec(const double *A, int rows, int cols, const double *x, double *y)
{
    int i, j;
    for (j = 0; j < cols; j++) y[j] = 0.0;
    for (i = 0; i < rows; i++)
        for (j = 0; j < cols; j++) y[j] += A[(size_t)i * cols + j] * x[i];
}

typedef struct {
    double prim, prim_norm, dual, dual_norm, gap, gap_norm;   /* unscaled */
    double prim_s, prim_s_norm, dual_s, dual_s_norm;           /* scaled (adaptive rho) */
} qpd_osqp_res;

/* residuals of (x, z, y) (scaled iterates); uses tn1..tn3, tm1 */
static void qpd_osqp_residuals(qpd_osqp_ws *w, const double *x, const double *z, const double *y,
                           qpd_osqp_res *r)
{
    const int n = w->n, m = w->m;
    double *px = w->tn1, *aty = w->tn2, *ax = w->tm1;
    double ci = 1.0 / w->c, xpx = 0.0, qx = 0.0, sc = 0.0;
    int i, j;
    qpd_mat_vec(w->P, n, n, x, px);
    qpd_mat_tvec(w->A, m, n, y, aty);
    qpd_mat_vec(w->A, m, n, x, ax);
    memset(r, 0, sizeof *r);
    for (i = 0; i < m; i++) {
        const double si = 1.0 / w->S[i];
        r->prim = fmax(r->prim, si * fabs(ax[i] - z[i]));
        r->prim_norm = fmax(r->prim_norm, fmax(si * fabs(ax[i]), si * fabs(z[i])));
        r->prim_s = fmax(r->prim_s, fabs(ax[i] - z[i]));
        r->prim_s_norm = fmax(r->prim_s_norm, fmax(fabs(ax[i]), fabs(z[i])));
        if (y[i] > 0 && w->u[i] < OSQP_INF_TEST) sc += w->u[i] * y[i];
        if (y[i] < 0 && w->l[i] > -OSQP_INF_TEST) sc += w->l[i] * y[i];
    }
    for (j = 0; j < n; j++) {
        const double di = 1.0 / w->D[j], rd = px[j] + w->q[j] + aty[j];
        r->dual = fmax(r->dual, ci * di * fabs(rd));
        r->dual_norm = fmax(r->dual_norm, ci * di * fmax(fmax(fabs(px[j]), fabs(aty[j])),
                                                         fabs(w->q[j])));
        r->dual_s = fmax(r->dual_s, fabs(rd));
        r->dual_s_norm = fmax(r->dual_s_norm, fmax(fmax(fabs(px[j]), fabs(aty[j])),
                                                   fabs(w->q[j])));
        xpx += x[j] * px[j];
        qx += w->q[j] * x[j];
    }
    /* primal minus dual objective: x'Px + q'x + u'max(y, 0) + l'min(y, 0) (unscaled) */
    r->gap = ci * fabs(xpx + qx + sc);
    r->gap_norm = ci * fmax(fmax(fabs(xpx), fabs(qx)), fabs(sc));
}

static int qpd_osqp_converged(const auvftc_osqp_settings *s, const qpd_osqp_res *r)
{
    return r->prim <= s->eps_abs + s->eps_rel * r->prim_norm &&
           r->dual <= s->eps_abs + s->eps_rel * r->dual_norm &&
           (!s->check_dualgap || r->gap <= s->eps_abs + s->eps_rel * r->gap_norm);
}

/* the primal infeasibility certificate dy (scaled, in tm2): ||E' dy|| small and
 * u'max(dy, 0) + l'min(dy, 0) < 0 in unscaled terms, dy normalised */
static int qpd_osqp_prim_infeasible(qpd_osqp_ws *w, const double *E, const double *lo,
                                const double *hi, double eps)
{
    const int n = w->n, m = w->m;
    double *dy = w->tm2, *etd = w->tn3, nrm = 0.0, lhs = 0.0;
    int i;
    for (i = 0; i < m; i++) {
        double v = w->S[i] * (w->y[i] - w->yp[i]);
        if (w->u[i] > OSQP_INF_TEST) v = fmin(v, 0.0);
        if (w->l[i] < -OSQP_INF_TEST) v = fmax(v, 0.0);
        dy[i] = v;
        nrm = fmax(nrm, fabs(v));
    }
    if (!(nrm > OSQP_DIV_TOL)) return 0;
    for (i = 0; i < m; i++) {
        dy[i] /= nrm;
        if (dy[i] > 0) lhs += fmin(hi[i], OSQP_INF) * dy[i];
        if (dy[i] < 0) lhs += fmax(lo[i], -OSQP_INF) * dy[i];
    }
    if (!(lhs < 0.0)) return 0;
    qpd_mat_tvec(E, m, n, dy, etd);
    return qpd_norm_inf(etd, n) < eps;
}

/* solution polishing; returns 1 if the polished (x, z, y) replaced the iterates, -1 if
 * they were kept (not better, or the reduced system not positive definite), 2 if no row
 * is guessed active (OSQP's "no active set detected": nothing polished) */
static int qpd_osqp_polish(qpd_osqp_ws *w, const auvftc_osqp_settings *s, const qpd_osqp_res *admm,
                       double *Kp, double *xp, double *yr, double *b, double *r1,
                       double *r2, double *t1)
{
    const int n = w->n, m = w->m;
    const double dl = s->delta;
    int act[AUVFTC_QP_M_MAX];   /* -1 lower active, +1 upper active, 0 inactive */
    int i, j, it, na = 0;
    qpd_osqp_res pr;
    for (i = 0; i < m; i++) {
        act[i] = 0;
        if (w->z[i] - w->l[i] < -w->y[i]) act[i] = -1;
        else if (w->u[i] - w->z[i] < w->y[i]) act[i] = 1;
        if (act[i]) na++;
        b[i] = act[i] < 0 ? w->l[i] : (act[i] > 0 ? w->u[i] : 0.0);
    }
    /* no active row guessed: nothing to polish, the ADMM answer is kept (as OSQP does; the
     * unconstrained optimum would pass the acceptance rule even where a row with a tiny
     * multiplier is active, the guess having missed it, and violate that row) */
    if (na == 0) return 2;
    /* reduced SPD form of the regularised system: (P + delta I + A_a' A_a / delta) dx =
     * r1 + A_a' r2 / delta, dy_a = (A_a dx - r2) / delta */
    for (i = 0; i < n; i++)
        for (j = 0; j <= i; j++) {
            double v = w->P[i * n + j] + (i == j ? dl : 0.0);
            int r;
            for (r = 0; r < m; r++)
                if (act[r]) v += w->A[(size_t)r * n + i] * w->A[(size_t)r * n + j] / dl;
            Kp[i * n + j] = v;
        }
    if (qpd_cholesky(Kp, n, 0.0) != 0) return -1;
    for (j = 0; j < n; j++) xp[j] = 0.0;
    for (i = 0; i < m; i++) yr[i] = 0.0;
    for (it = 0; it <= s->polish_refine_iter; it++) {
        /* residual of the unregularised system [P A_a'; A_a 0] [x; y_a] = [-q; b_a] */
        qpd_mat_vec(w->P, n, n, xp, r1);
        for (j = 0; j < n; j++) r1[j] = -w->q[j] - r1[j];
        for (i = 0; i < m; i++) {
            if (!act[i]) {
                r2[i] = 0.0;
                continue;
            }
            for (j = 0; j < n; j++) r1[j] -= w->A[(size_t)i * n + j] * yr[i];
            r2[i] = b[i] - qpd_dot(w->A + (size_t)i * n, xp, n);
        }
        memcpy(t1, r1, (size_t)n * sizeof(double));
        for (i = 0; i < m; i++)
            if (act[i])
                for (j = 0; j < n; j++) t1[j] += w->A[(size_t)i * n + j] * r2[i] / dl;
        qpd_chol_solve(Kp, n, t1);
        for (j = 0; j < n; j++) xp[j] += t1[j];
        for (i = 0; i < m; i++)
            if (act[i]) yr[i] += (qpd_dot(w->A + (size_t)i * n, t1, n) - r2[i]) / dl;
    }
    /* z = A x at the polished point (its primal residual is then 0, as in OSQP) */
    qpd_mat_vec(w->A, m, n, xp, w->tm2);
    qpd_osqp_residuals(w, xp, w->tm2, yr, &pr);
    if ((pr.prim < admm->prim && pr.dual < admm->dual) ||
        (pr.prim < admm->prim && admm->dual < 1e-10) ||
        (pr.dual < admm->dual && admm->prim < 1e-10)) {
        memcpy(w->x, xp, (size_t)n * sizeof(double));
        memcpy(w->z, w->tm2, (size_t)m * sizeof(double));
        memcpy(w->y, yr, (size_t)m * sizeof(double));
        return 1;
    }
    return -1;
}

int auvftc_osqp_solve(int n, int m, const double *H, const double *f, const double *E,
                      const double *lower, const double *upper, const double *x_warm,
                      const double *z_warm, const auvftc_osqp_settings *s, double *rho_io,
                      double *work, double *x, double *z, int *iterations, int *polished)
{
    qpd_osqp_ws w;
    double *p = work, rho;
    int i, j, k, status = AUVFTC_QP_MAX_ITER;
    qpd_osqp_res res;
    *iterations = 0;
    *polished = 0;
    if (n < 1 || n > AUVFTC_QP_N_MAX || m < 0 || m > AUVFTC_QP_M_MAX) return AUVFTC_QP_NUMERICAL;
    w.n = n;
    w.m = m;
    w.P = p; p += (size_t)n * n;
    w.K = p; p += (size_t)n * n;
    w.A = p; p += (size_t)m * n;
    w.q = p; p += n;
    w.D = p; p += n;
    w.x = p; p += n;
    w.xt = p; p += n;
    w.xp = p; p += n;
    w.tn1 = p; p += n;
    w.tn2 = p; p += n;
    w.tn3 = p; p += n;
    w.l = p; p += m;
    w.u = p; p += m;
    w.S = p; p += m;
    w.rho = p; p += m;
    w.z = p; p += m;
    w.zt = p; p += m;
    w.zp = p; p += m;
    w.y = p; p += m;
    w.yp = p; p += m;
    w.tm1 = p; p += m;
    w.tm2 = p; p += m;
    /* p: the polishing scratch (n * n + 4 n + 4 m) follows */
    memcpy(w.P, H, (size_t)n * n * sizeof(double));
    memcpy(w.A, E, (size_t)m * n * sizeof(double));
    memcpy(w.q, f, (size_t)n * sizeof(double));
    qpd_osqp_scale(&w, s->scaling);
    for (i = 0; i < m; i++) {
        w.l[i] = w.S[i] * fmax(lower[i], -OSQP_INF);
        w.u[i] = w.S[i] * fmin(upper[i], OSQP_INF);
    }
    rho = fmin(fmax(rho_io != NULL && *rho_io > 0 ? *rho_io : s->rho, OSQP_RHO_MIN),
               OSQP_RHO_MAX);
    qpd_osqp_rho_vec(&w, rho);
    if (qpd_osqp_factor(&w, s->sigma) != 0) {     /* OSQP: non-convex */
        for (j = 0; j < n; j++) x[j] = NAN;
        for (i = 0; i < m; i++) z[i] = NAN;
        return AUVFTC_QP_NUMERICAL;
    }
    /* warm start (OSQP's warm_start: x, y given, z = A x), scaled: x = D^-1 x, y = c S^-1 y */
    for (j = 0; j < n; j++)
        w.x[j] = s->warm_starting && x_warm != NULL ? x_warm[j] / w.D[j] : 0.0;
    for (i = 0; i < m; i++)
        w.y[i] = s->warm_starting && z_warm != NULL ? -z_warm[i] * w.c / w.S[i] : 0.0;
    qpd_mat_vec(w.A, m, n, w.x, w.z);
    for (k = 1; k <= s->max_iter; k++) {
        memcpy(w.xp, w.x, (size_t)n * sizeof(double));
        memcpy(w.zp, w.z, (size_t)m * sizeof(double));
        memcpy(w.yp, w.y, (size_t)m * sizeof(double));
        for (i = 0; i < m; i++) w.tm1[i] = w.rho[i] * w.z[i] - w.y[i];
        qpd_mat_tvec(w.A, m, n, w.tm1, w.xt);
        for (j = 0; j < n; j++) w.xt[j] += s->sigma * w.x[j] - w.q[j];
        qpd_chol_solve(w.K, n, w.xt);
        qpd_mat_vec(w.A, m, n, w.xt, w.zt);
        for (j = 0; j < n; j++) w.x[j] = s->alpha * w.xt[j] + (1.0 - s->alpha) * w.xp[j];
        for (i = 0; i < m; i++) {
            const double v = s->alpha * w.zt[i] + (1.0 - s->alpha) * w.zp[i] + w.y[i] / w.rho[i];
            w.z[i] = fmin(fmax(v, w.l[i]), w.u[i]);
            w.y[i] = w.rho[i] * (v - w.z[i]);
        }
        *iterations = k;
        if ((s->check_termination > 0 && k % s->check_termination == 0) || k == s->max_iter) {
            qpd_osqp_residuals(&w, w.x, w.z, w.y, &res);
            if (qpd_osqp_converged(s, &res)) {
                status = AUVFTC_QP_SOLVED;
                break;
            }
            if (qpd_osqp_prim_infeasible(&w, E, lower, upper, s->eps_prim_inf)) {
                status = AUVFTC_QP_INFEASIBLE;
                break;
            }
        }
        if (s->adaptive_rho && s->adaptive_rho_interval > 0 &&
            k % s->adaptive_rho_interval == 0 && k < s->max_iter) {
            double ratio, rho_new;
            qpd_osqp_residuals(&w, w.x, w.z, w.y, &res);
            ratio = (res.prim_s / (res.prim_s_norm + OSQP_DIV_TOL)) /
                    (res.dual_s / (res.dual_s_norm + OSQP_DIV_TOL) + OSQP_DIV_TOL);
            rho_new = fmin(fmax(rho * sqrt(ratio), OSQP_RHO_MIN), OSQP_RHO_MAX);
            if (rho_new > rho * s->adaptive_rho_tolerance ||
                rho_new < rho / s->adaptive_rho_tolerance) {
                rho = rho_new;
                if (rho_io != NULL) *rho_io = rho;   /* kept by the workspace (OSQP) */
                qpd_osqp_rho_vec(&w, rho);
                if (qpd_osqp_factor(&w, s->sigma) != 0) {
                    status = AUVFTC_QP_NUMERICAL;
                    break;
                }
            }
        }
    }
    if (status == AUVFTC_QP_INFEASIBLE || status == AUVFTC_QP_NUMERICAL) {
        /* OSQP leaves no solution (NaN) */
        for (j = 0; j < n; j++) x[j] = NAN;
        for (i = 0; i < m; i++) z[i] = NAN;
        return status;
    }
    if (status == AUVFTC_QP_SOLVED && s->polishing) {
        double *Kp = p, *xp2 = Kp + (size_t)n * n, *r1 = xp2 + n, *t1 = r1 + n;
        double *yr = t1 + n, *b = yr + m, *r2 = b + m;
        *polished = qpd_osqp_polish(&w, s, &res, Kp, xp2, yr, b, r1, r2, t1);
    }
    for (j = 0; j < n; j++) x[j] = w.D[j] * w.x[j];
    for (i = 0; i < m; i++) z[i] = -w.S[i] * w.y[i] / w.c;
    return status;
}

int auvftc_osqp_backend(int n, int m, const double *H, const double *f, const double *E,
                        const double *lower, const double *upper, const double *x_warm,
                        const double *z_warm, const auvftc_osqp_settings *s, double *rho_io,
                        double *work, double *x, double *z, int *iterations, int *polished,
                        double *kkt)
{
    int i, it2, status, finite = 1;
    status = auvftc_osqp_solve(n, m, H, f, E, lower, upper, x_warm, z_warm, s, rho_io, work,
                               x, z, iterations, polished);
    *kkt = NAN;
    for (i = 0; i < n; i++) finite = finite && isfinite(x[i]);
    if (status == AUVFTC_QP_SOLVED && s->kkt_check > 0 && finite) {
        *kkt = auvftc_qp_kkt_rel(n, m, H, f, E, lower, upper, x, z);
        if (!(*kkt <= s->kkt_check) && s->polishing) {
            /* polishing picked a wrong active set: re-solve unpolished */
            auvftc_osqp_settings s2 = *s;
            s2.polishing = 0;
            status = auvftc_osqp_solve(n, m, H, f, E, lower, upper, x_warm, z_warm, &s2,
                                       rho_io, work, x, z, &it2, polished);
            *iterations += it2;
            *kkt = status == AUVFTC_QP_SOLVED
                       ? auvftc_qp_kkt_rel(n, m, H, f, E, lower, upper, x, z) : NAN;
        }
        if (status == AUVFTC_QP_SOLVED && !(*kkt <= s->kkt_check)) status = AUVFTC_QP_NUMERICAL;
    }
    finite = 1;
    for (i = 0; i < n; i++) finite = finite && isfinite(x[i]);
    if (!finite) {             /* fallback_x: the warm start's x, or zeros */
        for (i = 0; i < n; i++) x[i] = x_warm != NULL && isfinite(x_warm[i]) ? x_warm[i] : 0.0;
        if (x_warm != NULL)
            for (i = 0; i < n; i++)
                if (!isfinite(x_warm[i])) {
                    for (int j = 0; j < n; j++) x[j] = 0.0;
                    break;
                }
        if (status == AUVFTC_QP_SOLVED) status = AUVFTC_QP_NUMERICAL;
    }
    finite = 1;
    for (i = 0; i < m; i++) finite = finite && isfinite(z[i]);
    if (!finite)
        for (i = 0; i < m; i++) z[i] = 0.0;
    return status;
}
