/* The projection recurrent neural network of SPEC §5 (thesis eq. 3.14-3.16), compiled.
 *
 *   W = D E H^-1 E' D,  q = -D E H^-1 f,  dz/dt = lam (P_X(W z + q - z) - W z - q),
 *   x = H^-1 (E' D z - f)
 *
 * with D = diag(E H^-1 E')^-1/2 (unit diagonal of W) and the bounds scaled by D. One call:
 * Cholesky H = L L', the unconstrained optimum a = -H^-1 f and, if a is feasible, that
 * answer (the network's equilibrium z = 0: the feasible-unconstrained shortcut); else
 * V = D (L^-1 E')' (so W = V V', exactly symmetric), the warm start, and explicit Euler
 * steps z += alpha (P_X(v) - s), v = s - z, s = W z + q, in neural time, with
 *   - the step from the spectrum of the current piece: on the piece whose clipped set is S
 *     the Jacobian's eigenvalues are {1} and eig(W_SS) (docs/qp.md), so alpha =
 *     2 / (1 + margin b), b = max(1, lambda_max(W_SS)) by power iteration, is stable and
 *     rate-optimal for the unclipped neurons; a residual that grows over a check interval
 *     switches to the global step 1.9 / (margin lambda_max(W)) for the rest of the solve;
 *   - an active-set polish: at each check where the clipped set differs from the last one
 *     tried, solve W_SS z_S = bound_S - q_S (z = 0 elsewhere) and accept it only if it is a
 *     fixed point of the network, ||P_X(s - z) - s||_inf <= tol (1 + ||s||_inf);
 *   - else the reference's stopping rule (estimated error residual / sqrt(a) below
 *     tol (1 + ||s||_inf), a from the measured contraction) and its Farkas test.
 * Pure C11 (libm only), loaded through ctypes by auvftc/qp/rnn_fast.py.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { SOLVED = 0, MAX_ITER = 1, INFEASIBLE = 2, NUMERICAL_ERROR = 3, NOT_PD = 4 };
/* settings vector (rnn_fast.py, SETTINGS_*) */
enum { S_TOL = 0, S_MAX_ITER = 1, S_CHECK = 2, S_EPS_INF = 3, S_LAM = 4, S_POLISH = 5,
       S_SHORTCUT = 6, S_SIZE = 7 };
/* info vector (rnn_fast.py, INFO_*) */
enum { I_ITERS = 0, I_RES = 1, I_NTIME = 2, I_POLISHED = 3, I_ATTEMPTS = 4, I_ALPHA = 5,
       I_ROWS = 6, I_SHORTCUT = 7, I_GLOBAL = 8, I_RETUNES = 9, I_SIZE = 10 };

#define DBL_EPS 2.220446049250313e-16
/* power iteration: relative change of the Rayleigh quotient to stop at, and a cap */
#define POWER_RTOL 1e-6
#define POWER_MAX 200
/* the estimate of lambda_max is from below: steps use margin * estimate */
#define LAMBDA_MARGIN 1.05
/* the global (always stable) Euler step, relative to 2 / lambda_max (SPEC §5: 1.9) */
#define GLOBAL_STEP 1.9
/* residual growth over a check interval that abandons the piece-wise step */
#define GROWTH_REJECT 1.5
/* a pivot of W_SS below this (W has unit diagonal) marks dependent active rows */
#define PIVOT_MIN 1e-10
/* polish rounds after the first on the clipped set of the polished state */
#define POLISH_ROUNDS 10
/* rows whose certificate entry is below this are zero (reference: RNNSolver._infeasible) */
#define CERT_ZERO 1e-9
/* rate assumed before one has been measured (rho = 0.99 per step, as the reference) */
#define RATE_UNKNOWN 0.01

static int cholesky(const double *A, double *L, int n)
{
    int i, j, l;
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (l = 0; l < j; l++) d -= L[j * n + l] * L[j * n + l];
        if (!(d > 0.0) || !isfinite(d)) return 0;
        d = sqrt(d);
        L[j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            double s = A[i * n + j];
            for (l = 0; l < j; l++) s -= L[i * n + l] * L[j * n + l];
            L[i * n + j] = s / d;
        }
        for (i = 0; i < j; i++) L[i * n + j] = 0.0;
    }
    return 1;
}

static void forward(const double *L, double *b, int n) /* b <- L^-1 b */
{
    int i, l;
    for (i = 0; i < n; i++) {
        double s = b[i];
        for (l = 0; l < i; l++) s -= L[i * n + l] * b[l];
        b[i] = s / L[i * n + i];
    }
}

static void backward(const double *L, double *b, int n) /* b <- L^-T b */
{
    int i, l;
    for (i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (l = i + 1; l < n; l++) s -= L[l * n + i] * b[l];
        b[i] = s / L[i * n + i];
    }
}

/* lambda_max of W restricted to the rows/columns in idx (all if idx == NULL), >= 0 */
static double power_max(const double *W, int k, const int *idx, int ns, double *t1,
                        double *t2)
{
    double lam = 0.0, nrm;
    int i, j, it;
    if (ns == 0) return 0.0;
    for (i = 0; i < ns; i++) t1[i] = 1.0 + 1e-3 * i; /* not orthogonal to a Perron-like top */
    for (it = 0; it < POWER_MAX; it++) {
        double num = 0.0, den = 0.0, lnew;
        for (i = 0; i < ns; i++) {
            const double *wi = W + (size_t)(idx ? idx[i] : i) * k;
            double s = 0.0;
            for (j = 0; j < ns; j++) s += wi[idx ? idx[j] : j] * t1[j];
            t2[i] = s;
            num += t1[i] * s;
            den += t1[i] * t1[i];
        }
        lnew = den > 0.0 ? num / den : 0.0;
        nrm = 0.0;
        for (i = 0; i < ns; i++) nrm += t2[i] * t2[i];
        nrm = sqrt(nrm);
        if (!(nrm > 0.0)) return lnew;
        for (i = 0; i < ns; i++) t1[i] = t2[i] / nrm;
        if (it > 2 && fabs(lnew - lam) <= POWER_RTOL * lnew) return lnew;
        lam = lnew;
    }
    return lam;
}

typedef struct {
    int k;
    const double *W, *q, *lo, *hi;
    double *s, *v, *r; /* s = Wz + q, v = s - z, r = P(v) - s */
} net_t;

/* one field evaluation at z: fills s, v, r; returns ||r||_inf, *smax = ||s||_inf */
static double field(const net_t *N, const double *z, double *smax)
{
    const int k = N->k;
    double rmax = 0.0, sm = 0.0;
    int i, j;
    for (i = 0; i < k; i++) {
        const double *wi = N->W + (size_t)i * k;
        double s = N->q[i], v, p;
        for (j = 0; j < k; j++) s += wi[j] * z[j];
        v = s - z[i];
        p = v < N->lo[i] ? N->lo[i] : (v > N->hi[i] ? N->hi[i] : v);
        N->s[i] = s;
        N->v[i] = v;
        N->r[i] = p - s;
        if (fabs(N->r[i]) > rmax || N->r[i] != N->r[i]) rmax = fabs(N->r[i]);
        if (fabs(s) > sm || s != s) sm = fabs(s);
    }
    *smax = sm;
    return rmax;
}

/* the clipped set of the last evaluation into mask; its size */
static int clipped(const net_t *N, unsigned char *mask)
{
    int i, c = 0;
    for (i = 0; i < N->k; i++) {
        mask[i] = (unsigned char)(N->v[i] < N->lo[i] ? 1 : (N->v[i] > N->hi[i] ? 2 : 0));
        c += mask[i] != 0;
    }
    return c;
}

/* the active-set polish on the clipped set mask (1: at lower, 2: at upper): solve
 * W_SS z_S = bound_S - q_S with z = 0 elsewhere. Rows of S that depend on earlier ones
 * (a pivot below PIVOT_MIN: e.g. an input row and the increment row of the same first
 * move, which are equal rows of E) are left out with z = 0, which changes nothing in x.
 * On return zp holds the polished state and N->s/v/r its field; the function returns
 * the fixed-point residual ||P_X(s - z) - s||_inf (>= 0). */
static double polish(net_t *N, const unsigned char *mask, double *zp, double *Ls,
                     int *idx, double *b, double *smax)
{
    const int k = N->k;
    int ns = 0, i, j, l;
    for (i = 0; i < k; i++) {
        const int r = i;
        const double *wr = N->W + (size_t)r * k;
        double dd;
        if (!mask[r]) continue;
        /* row ns of L: L[ns][j] = (W[r][idx j] - sum_l L[ns][l] L[j][l]) / L[j][j] */
        for (j = 0; j < ns; j++) {
            double acc = wr[idx[j]];
            for (l = 0; l < j; l++) acc -= Ls[ns * k + l] * Ls[j * k + l];
            Ls[ns * k + j] = acc / Ls[j * k + j];
        }
        dd = wr[r];
        for (l = 0; l < ns; l++) dd -= Ls[ns * k + l] * Ls[ns * k + l];
        if (!(dd > PIVOT_MIN)) continue; /* dependent on the rows taken: left out */
        Ls[ns * k + ns] = sqrt(dd);
        idx[ns++] = r;
    }
    memset(zp, 0, (size_t)k * sizeof(double));
    for (i = 0; i < ns; i++) {
        const int r = idx[i];
        b[i] = (mask[r] == 1 ? N->lo[r] : N->hi[r]) - N->q[r];
    }
    /* forward and back substitution with the (ns x ns, row stride k) factor */
    for (i = 0; i < ns; i++) {
        double acc = b[i];
        for (l = 0; l < i; l++) acc -= Ls[i * k + l] * b[l];
        b[i] = acc / Ls[i * k + i];
    }
    for (i = ns - 1; i >= 0; i--) {
        double acc = b[i];
        for (l = i + 1; l < ns; l++) acc -= Ls[l * k + i] * b[l];
        b[i] = acc / Ls[i * k + i];
    }
    for (i = 0; i < ns; i++) zp[idx[i]] = b[i];
    return field(N, zp, smax);
}

/* a polish sequence from the active set guess pmask (overwritten): the polish, then up
 * to POLISH_ROUNDS more on the clipped set of the polished state (a semismooth Newton
 * step on the network's fixed-point equation; the primal-dual active-set method), stopped
 * when the set repeats itself or the one before (a 2-cycle, which that method can fall
 * into). Returns 1 with zp a fixed point of the network to tol, else 0. */
static int polish_rounds(net_t *N, unsigned char *pmask, unsigned char *prev,
                         unsigned char *prev2, double *zp, double *Ls, int *idx, double *b,
                         double tol, double *res_out, double *attempts)
{
    const int k = N->k;
    int round;
    memset(prev2, 0, (size_t)k);
    for (round = 0; round <= POLISH_ROUNDS; round++) {
        double sp, rp;
        *attempts += 1.0;
        rp = polish(N, pmask, zp, Ls, idx, b, &sp);
        if (isfinite(rp) && rp <= tol * (1.0 + sp)) {
            *res_out = rp;
            return 1;
        }
        if (!isfinite(rp)) return 0;
        if (round) memcpy(prev2, prev, (size_t)k);
        memcpy(prev, pmask, (size_t)k);
        if (clipped(N, pmask) == 0 || memcmp(pmask, prev, (size_t)k) == 0 ||
            (round && memcmp(pmask, prev2, (size_t)k) == 0))
            return 0;
    }
    return 0;
}

static void copy(double *dst, const double *src, int n)
{
    memcpy(dst, src, (size_t)n * sizeof(double));
}

/*
 * rnn_fast: solve min 1/2 x'Hx + f'x  s.t.  lower <= E x <= upper  (H: n x n, E: m x n,
 * row-major) with the network. zwarm: (m,) warm start in the convention of QPResult.z
 * (H x + f = E' z), or NULL. Outputs x (n), z (m), info (I_SIZE). Returns a status code.
 */
int rnn_fast(int n, int m, const double *H, const double *f, const double *E,
             const double *lower, const double *upper, const double *zwarm,
             const double *set, double *x, double *z_out, double *info)
{
    const double tol = set[S_TOL], eps_inf = set[S_EPS_INF], lam = set[S_LAM];
    const long max_iter = (long)set[S_MAX_ITER];
    const int check = (int)set[S_CHECK] > 0 ? (int)set[S_CHECK] : 1;
    const int do_polish = set[S_POLISH] != 0.0, do_shortcut = set[S_SHORTCUT] != 0.0;
    double *L, *a, *V, *W, *q, *lo, *hi, *d, *z, *zp, *zs, *s, *v, *r, *t1, *t2, *Ws, *Ls, *u;
    double *buf;
    int *keep, *idx;
    unsigned char *mask, *tried, *tuned, *pmask, *pmask2, *pmask3;
    int k = 0, i, j, status = MAX_ITER, ntried = -1;
    size_t nbuf;
    net_t N;
    long it = 0;
    double res = INFINITY, res_prev = INFINITY, smax = 0.0, alpha, alpha_prev = -1.0, alpha_used;
    double alpha_global = -1.0, ntime = 0.0;

    memset(info, 0, I_SIZE * sizeof(double));
    memset(z_out, 0, (size_t)m * sizeof(double));
    nbuf = (size_t)n * n + 2 * (size_t)n + (size_t)m * n + 3 * (size_t)m * m + 12 * (size_t)m;
    buf = (double *)calloc(nbuf, sizeof(double)); /* zeroed: every read is defined */
    keep = (int *)malloc((size_t)(m > 0 ? 2 * m : 1) * sizeof(int));
    mask = (unsigned char *)malloc((size_t)(m > 0 ? 6 * m : 1));
    if (!buf || !keep || !mask) {
        free(buf); free(keep); free(mask);
        return NUMERICAL_ERROR;
    }
    idx = keep + m;
    tried = mask + m;
    tuned = mask + 2 * m;
    pmask = mask + 3 * m;
    pmask2 = mask + 4 * m;
    pmask3 = mask + 5 * m;
    L = buf; a = L + (size_t)n * n; V = a + n; W = V + (size_t)m * n; q = W + (size_t)m * m;
    lo = q + m; hi = lo + m; d = hi + m; z = d + m; zp = z + m; zs = zp + m; s = zs + m;
    v = s + m; r = v + m; t1 = r + m; t2 = t1 + m; Ws = t2 + m; Ls = Ws + (size_t)m * m;
    u = Ls + (size_t)m * m;

    /* 1. Cholesky and the unconstrained optimum a = -H^-1 f */
    if (!cholesky(H, L, n)) { status = NOT_PD; goto done_free; }
    for (i = 0; i < n; i++) a[i] = -f[i];
    forward(L, a, n);
    backward(L, a, n);
    for (i = 0; i < n; i++) x[i] = a[i];

    /* 2. the rows that constrain anything; a zero row needs 0 within its bounds */
    for (i = 0; i < m; i++) {
        const double *ei = E + (size_t)i * n;
        int nz = 0;
        if (!(isfinite(lower[i]) || isfinite(upper[i]))) continue;
        for (j = 0; j < n; j++) nz |= ei[j] != 0.0;
        if (!nz) {
            if (lower[i] > 0.0 || upper[i] < 0.0) { status = INFEASIBLE; goto done_free; }
            continue;
        }
        keep[k++] = i;
    }
    info[I_ROWS] = k;
    if (k == 0) { status = SOLVED; goto done_free; }

    /* 3. the shortcut: a feasible unconstrained optimum is the answer (z = 0) */
    {
        int feasible = 1;
        for (i = 0; i < k; i++) {
            const double *ei = E + (size_t)keep[i] * n;
            double si = 0.0;
            for (j = 0; j < n; j++) si += ei[j] * a[j];
            s[i] = si;
            if (!(si >= lower[keep[i]] && si <= upper[keep[i]])) feasible = 0;
        }
        if (feasible && do_shortcut) {
            info[I_SHORTCUT] = 1.0;
            status = SOLVED;
            res = 0.0;
            goto done_free;
        }
    }

    /* 4. V = D (L^-1 E_k')', W = V V' (unit diagonal), scaled q and bounds */
    for (i = 0; i < k; i++) {
        double *vi = V + (size_t)i * n, nrm = 0.0;
        copy(vi, E + (size_t)keep[i] * n, n);
        forward(L, vi, n);
        for (j = 0; j < n; j++) nrm += vi[j] * vi[j];
        d[i] = 1.0 / sqrt(nrm);
        for (j = 0; j < n; j++) vi[j] *= d[i];
        q[i] = d[i] * s[i];
        lo[i] = d[i] * lower[keep[i]];
        hi[i] = d[i] * upper[keep[i]];
    }
    for (i = 0; i < k; i++) {
        const double *vi = V + (size_t)i * n;
        W[(size_t)i * k + i] = 1.0;
        for (j = i + 1; j < k; j++) {
            const double *vj = V + (size_t)j * n;
            double acc = 0.0;
            int l;
            for (l = 0; l < n; l++) acc += vi[l] * vj[l];
            W[(size_t)i * k + j] = acc;
            W[(size_t)j * k + i] = acc;
        }
    }
    N.k = k; N.W = W; N.q = q; N.lo = lo; N.hi = hi; N.s = s; N.v = v; N.r = r;

    /* 5. warm start (scaled), the piece of z(0) and its step */
    for (i = 0; i < k; i++) z[i] = zwarm ? zwarm[keep[i]] / d[i] : 0.0;
    res = field(&N, z, &smax);
    {
        int ns = clipped(&N, tuned), c = 0;
        for (i = 0; i < k; i++)
            if (tuned[i]) idx[c++] = i;
        alpha = 2.0 / (1.0 + LAMBDA_MARGIN * fmax(1.0, power_max(W, k, idx, ns, t1, t2)));
    }

    /* 5b. with a warm start, one polish sequence first from the active set the
     *     unconstrained optimum suggests (the clipped set at z = 0: the rows a violates),
     *     because a shifted warm start can carry rows that are no longer active and decay
     *     slowly (measured on the stress stream: 1136 steps warm against 121 cold) */
    if (do_polish && zwarm) {
        double sp, rp = 0.0;
        memset(zp, 0, (size_t)k * sizeof(double));
        field(&N, zp, &sp);
        if (clipped(&N, pmask) > 0 &&
            polish_rounds(&N, pmask, pmask2, pmask3, zp, Ls, idx, t1, tol, &rp,
                          &info[I_ATTEMPTS])) {
            copy(z, zp, k);
            res = rp;
            info[I_POLISHED] = 1.0;
            status = SOLVED;
            goto output;
        }
        res = field(&N, z, &smax); /* back to the warm start's field */
    }

    /* 6. Euler steps, checks after the first step and every `check` steps */
    {
        long next = 1, since = 0;
        res_prev = INFINITY;
        copy(zs, z, k);
        while (it < max_iter) {
            double smax_c, scale;
            int ns;
            /* r holds the field at z: step */
            for (i = 0; i < k; i++) z[i] += alpha * r[i];
            it++;
            ntime += alpha / lam;
            res = field(&N, z, &smax_c);
            if (++since < next && it < max_iter) continue;
            /* a check, at the state z (the reference measures before its last step; here
             * the residual of the current state is at hand and no worse a measure) */
            scale = 1.0 + smax_c;
            if (!isfinite(res) || !isfinite(scale)) {
                if (alpha_global > 0.0 && alpha == alpha_global) {
                    status = NUMERICAL_ERROR;
                    copy(z, zs, k);
                    break;
                }
                copy(z, zs, k); /* back to the last check, global step from now on */
                alpha_global = GLOBAL_STEP / (LAMBDA_MARGIN * fmax(1.0, power_max(W, k, NULL, k, t1, t2)));
                alpha = alpha_global;
                res = field(&N, z, &smax_c);
                res_prev = INFINITY;
                since = 0; next = check;
                continue;
            }
            ns = clipped(&N, mask);
            if (do_polish && ns > 0 && (ntried < 0 || memcmp(mask, tried, (size_t)k) != 0)) {
                /* the polish on the network's clipped set (then polish_rounds) */
                double rp = 0.0;
                int accepted;
                memcpy(tried, mask, (size_t)k);
                ntried = ns;
                memcpy(pmask, mask, (size_t)k);
                accepted = polish_rounds(&N, pmask, pmask2, pmask3, zp, Ls, idx, t1, tol, &rp,
                                         &info[I_ATTEMPTS]);
                if (accepted) {
                    copy(z, zp, k);
                    res = rp;
                    info[I_POLISHED] = 1.0;
                    status = SOLVED;
                    break;
                }
                res = field(&N, z, &smax_c); /* restore s, v, r of the iterate */
            }
            {
                /* the contraction measured over this interval, if the previous one used
                 * the same step (else the rate is unknown) */
                double a_est;
                if (alpha_prev == alpha && res_prev > 0.0 && isfinite(res_prev)) {
                    const double rho = res > 0.0 ? pow(res / res_prev, 1.0 / (double)since) : 0.0;
                    a_est = rho < 1.0 ? (1.0 - rho) / alpha : 0.0;
                } else {
                    a_est = RATE_UNKNOWN / alpha;
                }
                if (res == 0.0 || (a_est > 0.0 && res <= tol * scale * sqrt(a_est))) {
                    status = SOLVED;
                    break;
                }
                if (res >= 0.5 * res_prev) {
                    double zmax = 0.0;
                    for (i = 0; i < k; i++) zmax = fmax(zmax, fabs(z[i]));
                    if (res <= 64.0 * DBL_EPS * (scale + zmax) * sqrt((double)k)) {
                        status = SOLVED; /* at the rounding floor */
                        break;
                    }
                }
            }
            /* Farkas test once past 10 checks' worth of steps and progressing slowly */
            if (it >= 10L * check && res >= 0.5 * res_prev) {
                double nrm = 0.0;
                for (i = 0; i < k; i++) nrm = fmax(nrm, fabs(r[i]));
                if (nrm > 0.0) {
                    double wy = 0.0, support = 0.0, size = 0.0;
                    int ok = 1;
                    for (i = 0; i < k; i++) {
                        t1[i] = -r[i] / nrm;
                        if (fabs(t1[i]) <= CERT_ZERO) t1[i] = 0.0;
                    }
                    for (i = 0; i < k && ok; i++) {
                        double acc = 0.0;
                        for (j = 0; j < k; j++) acc += W[(size_t)i * k + j] * t1[j];
                        wy = fmax(wy, fabs(acc));
                        if (t1[i] > 0.0) {
                            if (!isfinite(hi[i])) ok = 0; else { support += hi[i] * t1[i]; size = fmax(size, fabs(hi[i])); }
                        } else if (t1[i] < 0.0) {
                            if (!isfinite(lo[i])) ok = 0; else { support += lo[i] * t1[i]; size = fmax(size, fabs(lo[i])); }
                        }
                    }
                    if (ok && wy <= eps_inf && support < -eps_inf * (1.0 + size)) {
                        status = INFEASIBLE;
                        break;
                    }
                }
            }
            /* step control: growth -> the global step; a new settled piece -> its step */
            if (res > GROWTH_REJECT * res_prev && alpha_global < 0.0) {
                copy(z, zs, k);
                alpha_global = GLOBAL_STEP / (LAMBDA_MARGIN * fmax(1.0, power_max(W, k, NULL, k, t1, t2)));
                alpha = alpha_global;
                res = field(&N, z, &smax_c);
                res_prev = INFINITY;
                alpha_prev = -1.0;
                since = 0; next = check;
                info[I_GLOBAL] = 1.0;
                continue;
            }
            alpha_used = alpha;
            if (alpha_global < 0.0 && memcmp(mask, tuned, (size_t)k) != 0) {
                int c = 0;
                memcpy(tuned, mask, (size_t)k);
                for (i = 0; i < k; i++)
                    if (mask[i]) idx[c++] = i;
                alpha = 2.0 / (1.0 + LAMBDA_MARGIN * fmax(1.0, power_max(W, k, idx, c, t1, t2)));
                info[I_RETUNES] += 1.0;
            }
            alpha_prev = alpha_used;
            res_prev = res;
            copy(zs, z, k);
            since = 0;
            next = check;
        }
    }

output:
    /* 7. output x = a + L^-T (V' z), z unscaled */
    if (status != NUMERICAL_ERROR) {
        for (j = 0; j < n; j++) u[j] = 0.0;
        for (i = 0; i < k; i++) {
            const double *vi = V + (size_t)i * n;
            for (j = 0; j < n; j++) u[j] += z[i] * vi[j];
        }
        backward(L, u, n);
        for (j = 0; j < n; j++) x[j] = a[j] + u[j];
        for (i = 0; i < k; i++) z_out[keep[i]] = d[i] * z[i];
        for (j = 0; j < n; j++)
            if (!isfinite(x[j])) status = NUMERICAL_ERROR;
    }
    info[I_ALPHA] = alpha;

done_free:
    info[I_ITERS] = (double)it;
    info[I_RES] = res;
    info[I_NTIME] = ntime;
    free(buf);
    free(keep);
    free(mask);
    return status;
}
