/* Sensor FDI of the standalone DualEKF unit (sensor_fdi_core.h; docs/spec.md §12,
 * docs/sensor_faults.md): SensorFDI, SensorBank and DualEKF._sensor_step in C.
 *
 * Every function mirrors the Python one named in its comment, step by step and in the
 * same order, so that the decisions (flags, exclusions, detection times) are the same
 * and the real values agree to the rounding of the sums (numpy's and LAPACK's against
 * the plain loops here).
 *
 * Strict C11, libc and libm only; no globals but constant tables; no I/O.
 */
#include "sensor_fdi_core.h"

#include <math.h>
#include <string.h>

/* sym, eigh3, wrap_angle, chol_inv: the dual EKF kernel's own */
#include "../../observers/kernel/dekf_common.h"

#define NCH SFDI_NCH
#define WMAX SFDI_WINDOW_MAX
#define NMAX SFDI_NMAX
#define NG 3
/* sensor_fdi.score_statistic: eigenvalues below this fraction of the largest dropped */
#define PINV_RTOL 1e-10
/* the start_s comparison's slack (SensorFDI.step: t >= start_s - 1e-9) */
#define START_SLACK 1e-9
#define PI_VALUE 3.14159265358979323846

/* ---- the chi-square quantile ----------------------------------------------------------- */

/* The upper regularized incomplete gamma Q(a, x) of a = dof / 2 and the gamma density
 * g(x) = x^(a-1) e^-x / Gamma(a), for an integer dof, from the closed forms (Abramowitz &
 * Stegun 6.5.13 and 26.4.4-26.4.5; sums of positive terms, hence accurate relative to Q
 * in the upper tail the thresholds live in):
 *   dof = 2m:     Q = e^-x sum_{j<m} x^j / j!,                 g = e^-x x^(m-1) / (m-1)!
 *   dof = 2m + 1: Q = erfc(sqrt x) + e^-x sum_{j=1..m} x^(j-1/2) / Gamma(j + 1/2),
 *                 g = its last term (m >= 1), e^-x / sqrt(pi x) (m = 0).
 * The terms are formed by the recurrence t_j = t_(j-1) x / (j or j - 1/2), starting from
 * e^-x; far in the tail (x > 700, e^-x subnormal) in logarithms. */
static void chi2_upper(int dof, double x, double *Q, double *g)
{
    const int m = dof / 2, odd = dof % 2;
    const int logs = x > 700.0;
    double sum = 0.0, last = 0.0, lt;
    int j;
    if (!odd) {
        /* j = 0 .. m-1: t_0 = e^-x, t_j = t_(j-1) x / j */
        double t = exp(-x);
        lt = -x;
        for (j = 0; j < m; j++) {
            if (j > 0) {
                t = t * x / j;
                lt += log(x / j);
            }
            last = logs ? exp(lt) : t;
            sum += last;
        }
        *Q = sum;
        *g = last;
        return;
    }
    sum = erfc(sqrt(x));
    if (m == 0) {
        *Q = sum;
        *g = exp(-x) / sqrt(PI_VALUE * x);
        return;
    }
    {
        /* t_1 = e^-x x^(1/2) / Gamma(3/2), t_(j+1) = t_j x / (j + 1/2) */
        double t = exp(-x) * sqrt(x) * (2.0 / sqrt(PI_VALUE));
        lt = -x + 0.5 * log(x) + log(2.0 / sqrt(PI_VALUE));
        for (j = 1; j <= m; j++) {
            if (j > 1) {
                t = t * x / (j - 0.5);
                lt += log(x / (j - 0.5));
            }
            last = logs ? exp(lt) : t;
            sum += last;
        }
    }
    *Q = sum;
    *g = last;
}

/* The lower regularized incomplete gamma P(a, x) = 1 - Q of a = dof / 2 and the density
 * g(x), for the lower tail (alpha > 1/2), where 1 - Q would lose the relative accuracy:
 * the series P = e^-x x^a / Gamma(a + 1) sum_k x^k / ((a + 1) .. (a + k)) (A & S 6.5.29),
 * with e^-x x^a / Gamma(a + 1) formed as a product (Gamma(a + 1) = m! or
 * Gamma(3/2) (3/2 + 1) .. (m + 1/2)), and g = that prefactor times a / x. */
static void chi2_lower(int dof, double x, double *P, double *g)
{
    const int m = dof / 2, odd = dof % 2;
    const double a = 0.5 * dof;
    double pre, term = 1.0, sum = 1.0;
    int j;
    if (odd) {
        pre = exp(-x) * sqrt(x) * (2.0 / sqrt(PI_VALUE));
        for (j = 1; j <= m; j++) pre = pre * x / (j + 0.5);
    } else {
        pre = exp(-x);
        for (j = 1; j <= m; j++) pre = pre * x / j;
    }
    for (j = 1; j < 100000; j++) {
        term = term * x / (a + j);
        sum += term;
        if (term <= 1e-17 * sum) break;
    }
    *P = pre * sum;
    *g = pre * a / x;
}

/* scipy.stats.chi2.isf(alpha, dof): the q with P(chi2_dof > q) = alpha. Newton's method
 * on ln Q(dof / 2, x) = ln alpha in x = q / 2 (ln P = ln (1 - alpha) for alpha > 1/2;
 * either is nearly linear in x on its tail: quadratic convergence within a few steps),
 * from the Wilson-Hilferty approximation q = dof (1 - 2 / (9 dof) + z sqrt(2 / (9 dof)))^3
 * with z the normal quantile of 1 - alpha (Abramowitz & Stegun 26.2.23, |error| <
 * 4.5e-4). Stops when a step is below 1e-15 of x (or after 100 steps). Accurate to about
 * 1e-14 relative for alpha >= 1e-290 (tests/test_standalone_dual_ekf.py against scipy). */
double sfdi_chi2_isf(double alpha, int dof)
{
    const int lower = alpha > 0.5;
    double p, t, z, h, x, q, target;
    int it;
    if (!(alpha > 0.0 && alpha < 1.0) || dof < 1) return NAN;
    p = lower ? 1.0 - alpha : alpha;          /* exact for alpha in [1/2, 1) (Sterbenz) */
    target = log(p);
    t = sqrt(-2.0 * log(p));
    z = t - (2.515517 + 0.802853 * t + 0.010328 * t * t)
                / (1.0 + 1.432788 * t + 0.189269 * t * t + 0.001308 * t * t * t);
    if (lower) z = -z;
    h = 2.0 / (9.0 * dof);
    q = 1.0 - h + z * sqrt(h);
    q = dof * q * q * q;
    if (!(q > 0.0)) q = dof * 1e-3;            /* Wilson-Hilferty fails far in the lower tail */
    x = 0.5 * q;
    for (it = 0; it < 100; it++) {
        double F, g, step, xn;
        if (lower) chi2_lower(dof, x, &F, &g);
        else chi2_upper(dof, x, &F, &g);
        if (!(F > 0.0) || !(g > 0.0)) {
            /* underflow far beyond the quantile (a start too far out): step back */
            x *= 0.75;
            continue;
        }
        /* d ln Q / dx = -g / Q, d ln P / dx = g / P */
        step = (log(F) - target) * F / g;
        xn = lower ? x - step : x + step;
        if (!(xn > 0.0)) xn = 0.5 * x;           /* stay in the domain */
        if (fabs(xn - x) <= 1e-15 * xn) {
            x = xn;
            break;
        }
        x = xn;
    }
    return 2.0 * x;
}

double sfdi_wrap_angle(double a)
{
    return wrap_angle(a);
}

/* ---- small dense linear algebra (row-major; observers/kernel/dual_ekf_step.c's) ------- */

/* sensor_fdi.score_statistic: Z' V^+ Z of Z (3), V (3 x 3) symmetric PSD */
static double score_statistic(const double *Z, const double *V0)
{
    double V[9], ev[3], U[9], acc = 0.0;
    int i, j, l;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) V[3 * i + j] = 0.5 * (V0[3 * i + j] + V0[3 * j + i]);
    eigh3(V, ev, U);
    if (!(ev[2] > 0.0)) return 0.0;
    for (j = 0; j < 3; j++) {
        double z = 0.0;
        if (!(ev[j] > PINV_RTOL * ev[2])) continue;
        for (l = 0; l < 3; l++) z += U[l * 3 + j] * Z[l];
        acc += z * z / ev[j];
    }
    return acc;
}

/* ---- settings ---------------------------------------------------------------------------- */

/* max(1, int(round(seconds / Ts))) with Python's round (halves to even); -1 beyond 2^31 */
static int count_samples(double seconds, double Ts)
{
    const double v = seconds / Ts;
    double f;
    if (!(v >= 0.0) || !(v < 2147483647.0)) return -1;
    f = floor(v);
    if (v - f > 0.5 || (v - f == 0.5 && fmod(f, 2.0) != 0.0)) f += 1.0;
    return f < 1.0 ? 1 : (int)f;
}

int sfdi_init(sfdi_consts *c, double Ts, double alpha, double gate_alpha, double window_s,
              double stuck_s, double start_s, double recovery_s, double bias_window_s,
              int exclude, double exclusion_scale, int bank, double bank_window_s,
              double confirm_s, double confirm_ambiguous_s, auvftc_err *err)
{
    static const char *const KEYS[6] = {"window_s", "stuck_s", "recovery_s",
                                        "bank_window_s", "confirm_s", "confirm_ambiguous_s"};
    const double secs[6] = {window_s, stuck_s, recovery_s, bank_window_s, confirm_s,
                            confirm_ambiguous_s};
    int counts[6], i, n;
    memset(c, 0, sizeof(*c));
    for (i = 0; i < 6; i++) {
        counts[i] = count_samples(secs[i], Ts);
        if (counts[i] < 0)
            return auvftc_fail(err, "'sensor_fdi.%s' (in parameter 'settings') / 'Ts' = %g "
                               "samples: too many", KEYS[i], secs[i] / Ts);
    }
    if (counts[0] > WMAX || counts[3] > WMAX)
        return auvftc_fail(err, "'sensor_fdi.%s' (in parameter 'settings') = %g s is %d "
                           "samples of 'Ts'; the standalone unit keeps at most %d",
                           counts[0] > WMAX ? "window_s" : "bank_window_s",
                           counts[0] > WMAX ? window_s : bank_window_s,
                           counts[0] > WMAX ? counts[0] : counts[3], WMAX);
    c->Ts = Ts;
    c->start_s = start_s;
    c->exclusion_scale = exclusion_scale;
    c->exclude = exclude;
    c->bank = bank;
    c->L = counts[0];
    c->n_stuck = counts[1];
    c->n_recover = counts[2];
    c->L_bank = counts[3];
    c->n_confirm = counts[4];
    c->n_confirm_ambiguous = counts[5];
    c->beta = Ts / bias_window_s < 1.0 ? Ts / bias_window_s : 1.0;
    /* the chi-square thresholds (SensorFDI.__init__) */
    c->h_gate = sfdi_chi2_isf(gate_alpha, 1);
    c->h_mean = sfdi_chi2_isf(alpha / c->L, 1);
    c->h_var[0] = INFINITY;                        /* one sample: no variance about the mean */
    for (n = 2; n <= c->L; n++) c->h_var[n - 1] = sfdi_chi2_isf(alpha, n - 1);
    c->h_bias = sqrt(sfdi_chi2_isf(alpha, 1));
    c->h_bank = sfdi_chi2_isf(alpha / c->L_bank, 1);
    c->h1 = sfdi_chi2_isf(alpha, 1);
    c->h3 = sfdi_chi2_isf(alpha, 3);
    return 0;
}

void sfdi_reset(const sfdi_consts *c, sfdi_state *s, sfdi_bank *b, int n, const double *x0,
                const double *P0)
{
    int i;
    (void)c;
    memset(s, 0, sizeof(*s));
    s->t_det = -1.0;                               /* NOT_DETECTED */
    memset(b, 0, sizeof(*b));
    for (i = 0; i < NCH; i++) {
        memcpy(b->x[i], x0, (size_t)n * sizeof(double));
        memcpy(b->P[i], P0, (size_t)n * n * sizeof(double));
    }
}

/* ---- the tests (SensorFDI) ------------------------------------------------------------- */

/* sensor_fdi._normalised: sd_i = sqrt(max(S_ii, 0)), z_i = eps_i / sd_i (0 where sd_i = 0) */
static void normalised(const double *eps, const double *S_diag, double *sd, double *z)
{
    int i;
    for (i = 0; i < NCH; i++) {
        sd[i] = sqrt(S_diag[i] > 0.0 ? S_diag[i] : 0.0);
        z[i] = sd[i] > 0.0 ? eps[i] / sd[i] : 0.0;
    }
}

/* SensorFDI.bank_candidate: the channel the one-channel-out filters isolate, or -1.
 * actuator_ok may be NULL (no actuator hypothesis). */
static int bank_candidate(const sfdi_consts *c, const double *bank_G, const int *actuator_ok,
                          const int *excluded)
{
    double G[NCH], other = INFINITY, separation;
    int i, best = 0;
    for (i = 0; i < NCH; i++) G[i] = excluded[i] ? INFINITY : bank_G[i];
    for (i = 1; i < NCH; i++)                      /* numpy.argmin: the first smallest */
        if (G[i] < G[best]) best = i;
    for (i = 0; i < NCH; i++)
        if (i != best && G[i] < other) other = G[i];
    separation = other - G[best];
    if (!(G[best] < c->h_bank && separation > c->h1)) return -1;
    return (actuator_ok == NULL || actuator_ok[best]) ? best : -1;
}

/* the outcome of SensorFDI.step beyond the new state */
typedef struct {
    double eps[NCH], R_scale[NCH];
    int excluded[NCH], alarms[NCH], undated[NCH];
} decision;

/* SensorFDI.step (the Python docstring's arguments; bank_G NULL: no bank, bank_ok NULL:
 * no actuator hypothesis in the bank; C_gamma is always given beside the dual EKF).
 * s0 the old state, s the new one. */
static void fdi_step(const sfdi_consts *c, const sfdi_state *s0, const double *y,
                     const double *eps, const double *S_diag, double t, const double *C_gamma,
                     const double *bank_G, const int *bank_ok, int defer, int actuator_alarm,
                     sfdi_state *s, decision *d)
{
    const int L = c->L;
    const int started = t >= c->start_s - START_SLACK;
    double sd[NCH], z[NCH], sums[NCH], glr[NCH], nis[NCH], sq[NCH];
    int gate[NCH], mean_alarm[NCH], stuck[NCH], repeated[NCH], persistent[NCH], alarm[NCH];
    int flag[NCH], excluded[NCH], for_noise[NCH], exclude[NCH];
    int pos, seen, n, i, j, m;
    *s = *s0;
    normalised(eps, S_diag, sd, z);
    for (i = 0; i < NCH; i++)
        gate[i] = z[i] * z[i] > c->h_gate && !defer && !actuator_alarm;
    pos = (int)s0->pos;
    seen = (int)s0->seen;
    for (i = 0; i < NCH; i++) s->zbuf[pos][i] = (gate[i] || defer) ? 0.0 : z[i];
    n = seen + 1 < L ? seen + 1 : L;
    /* the windows, newest first: cumulative sums, the GLR over the lengths, the sum of
     * squares about the mean */
    for (i = 0; i < NCH; i++) {
        sums[i] = 0.0;
        sq[i] = 0.0;
        glr[i] = -INFINITY;
    }
    for (m = 0; m < n; m++) {
        const int r = ((pos - m) % L + L) % L;
        for (i = 0; i < NCH; i++) {
            const double v = s->zbuf[r][i];
            double g;
            sums[i] += v;
            sq[i] += v * v;
            g = sums[i] * sums[i] / (m + 1);
            if (g > glr[i]) glr[i] = g;
        }
    }
    for (i = 0; i < NCH; i++) {
        nis[i] = sq[i] - sums[i] * sums[i] / n;
        mean_alarm[i] = glr[i] > c->h_mean;
    }
    {
        /* the actuator hypothesis on the same window */
        double w[NCH], used[NCH], Za[3] = {0.0, 0.0, 0.0}, Va[9], T_a;
        memset(Va, 0, sizeof(Va));
        for (i = 0; i < NCH; i++) {
            w[i] = sd[i] > 0.0 ? 1.0 / (sd[i] * sd[i]) : 0.0;
            used[i] = (gate[i] || defer) ? 0.0 : eps[i];
        }
        for (j = 0; j < 3; j++) {
            double acc = 0.0;
            for (i = 0; i < NCH; i++) acc += C_gamma[i * 3 + j] * (w[i] * used[i]);
            s->abuf[pos][j] = acc;
        }
        for (j = 0; j < 3; j++)
            for (m = 0; m < 3; m++) {
                double acc = 0.0;
                for (i = 0; i < NCH; i++) acc += C_gamma[i * 3 + j] * (w[i] * C_gamma[i * 3 + m]);
                s->abuf[pos][3 + 3 * j + m] = acc;
            }
        for (m = 0; m < n; m++) {
            const int r = ((pos - m) % L + L) % L;
            for (j = 0; j < 3; j++) Za[j] += s->abuf[r][j];
            for (j = 0; j < 9; j++) Va[j] += s->abuf[r][3 + j];
        }
        T_a = score_statistic(Za, Va);
        for (i = 0; i < NCH; i++)
            mean_alarm[i] = mean_alarm[i] && (sums[i] * sums[i] / n - c->h1 > T_a - c->h3);
    }
    if (bank_G != NULL) {
        /* isolation by the bank, from a mean alarm on, for confirm_s in a row */
        int fx[NCH], best, cand[NCH], any_mean = 0;
        for (i = 0; i < NCH; i++) {
            fx[i] = s0->flag[i] > 0.5 && s0->excluded[i] > 0.5;
            any_mean |= mean_alarm[i];
            cand[i] = 0;
        }
        best = bank_candidate(c, bank_G, bank_ok, fx);
        if (best >= 0 && !defer && (any_mean || s0->confirm[best] > 0)) cand[best] = 1;
        for (i = 0; i < NCH; i++) {
            s->confirm[i] = cand[i] ? s0->confirm[i] + 1 : 0.0;
            mean_alarm[i] = s->confirm[i] >= (actuator_alarm ? c->n_confirm_ambiguous
                                                             : c->n_confirm);
        }
    }
    for (i = 0; i < NCH; i++) {
        const int repeat = seen > 0 && y[i] == s0->y_prev[i];
        s->stuck[i] = repeat ? s0->stuck[i] + 1 : 0.0;
        s->y_prev[i] = y[i];
    }
    if (defer)
        for (i = 0; i < NCH; i++) {
            mean_alarm[i] = 0;
            nis[i] = 0.0;
        }
    /* three gated samples within the window: a noise increase */
    for (i = 0; i < NCH; i++) {
        repeated[i] = gate[i] && s0->prev_gate[i] > 0 && (seen + 1 - s0->prev_gate[i] < L);
        s->prev_gate[i] = gate[i] ? s0->last_gate[i] : s0->prev_gate[i];
        s->last_gate[i] = gate[i] ? (double)(seen + 1) : s0->last_gate[i];
    }
    for (i = 0; i < NCH; i++) {
        stuck[i] = s->stuck[i] >= c->n_stuck;
        persistent[i] = mean_alarm[i] || nis[i] > c->h_var[n - 1] || stuck[i] || repeated[i];
        alarm[i] = gate[i] || persistent[i];
        flag[i] = s0->flag[i] > 0.5;
        excluded[i] = s0->excluded[i] > 0.5;
        for_noise[i] = s0->excluded[i] > 1.5;
        d->undated[i] = persistent[i] && !excluded[i] && mean_alarm[i] && !stuck[i] && started;
    }
    if (started) {
        int rising[NCH], any_rising = 0, any_new = 0;
        for (i = 0; i < NCH; i++) {
            rising[i] = alarm[i] && !flag[i];
            any_rising |= rising[i];
            any_new |= persistent[i] && !excluded[i];
        }
        if (any_rising && s0->t_det < 0) s->t_det = t;
        if (any_new && bank_G != NULL) {
            /* the tests restart on the innovations of the filter after the exclusion */
            memset(s->zbuf, 0, sizeof(s->zbuf));
            memset(s->abuf, 0, sizeof(s->abuf));
        }
        for (i = 0; i < NCH; i++) {
            const int shift = mean_alarm[i] || stuck[i];
            double b_sd;
            int upd, calm, readmitted, no_gate, recovered;
            for_noise[i] = (excluded[i] ? for_noise[i] : (persistent[i] && !shift)) && !shift;
            excluded[i] = excluded[i] || persistent[i];
            s->bias[i] = rising[i] ? 0.0 : s0->bias[i];
            flag[i] = flag[i] || alarm[i];
            upd = flag[i] && ((excluded[i] && !for_noise[i]) || !gate[i]);
            if (upd) s->bias[i] = s->bias[i] + c->beta * (eps[i] - s->bias[i]);
            b_sd = sqrt(c->beta / (2.0 - c->beta)) * sd[i];
            calm = !persistent[i] && fabs(s->bias[i]) <= c->h_bias * b_sd;
            s->quiet[i] = (flag[i] && calm) ? s0->quiet[i] + 1 : 0.0;
            readmitted = flag[i] && s->quiet[i] >= c->n_recover;
            no_gate = s->last_gate[i] <= 0 || (seen + 1 - s->last_gate[i] >= c->n_recover);
            recovered = readmitted && no_gate;
            flag[i] = flag[i] && !recovered;
            excluded[i] = excluded[i] && !readmitted;
            if (recovered) s->quiet[i] = 0.0;
            if (!flag[i]) s->bias[i] = 0.0;
        }
    }
    for (i = 0; i < NCH; i++) {
        s->flag[i] = flag[i] ? 1.0 : 0.0;
        s->excluded[i] = excluded[i] ? (for_noise[i] ? 2.0 : 1.0) : 0.0;
        exclude[i] = c->exclude ? ((flag[i] && excluded[i]) || gate[i]) : 0;
        if (!started) exclude[i] = 0;
        d->eps[i] = exclude[i] ? 0.0 : eps[i];
        d->R_scale[i] = exclude[i] ? c->exclusion_scale : 1.0;
        d->excluded[i] = flag[i] && excluded[i];
        d->alarms[i] = alarm[i] && started;
    }
    s->pos = (double)((pos + 1) % L);
    s->seen = (double)(seen + 1);
}

/* ---- the bank (SensorBank) ------------------------------------------------------------- */

/* sensor_fdi.scaled_noise on 6 x 6: R_ij sqrt(s_i) sqrt(s_j) */
static void scaled_noise(const double *R, const double *scale, double *Rs)
{
    double r[NCH];
    int i, j;
    for (i = 0; i < NCH; i++) r[i] = sqrt(scale[i]);
    for (i = 0; i < NCH; i++)
        for (j = 0; j < NCH; j++) Rs[i * NCH + j] = R[i * NCH + j] * (r[i] * r[j]);
}

/* SensorBank._innovation: y - C x- (heading wrapped) */
static void innovation(const double *y, const double *xp, int wrap, double *eps)
{
    int i;
    for (i = 0; i < NCH; i++) eps[i] = y[i] - xp[i];
    if (wrap) eps[2] = wrap_angle(eps[2]);
}

/* SensorBank.step on the state b in place (each filter's old estimate is read before it
 * is replaced); G, T (6) the filters' statistics; xps (6 x n), Pps (6 x n x n) their
 * predictions. C_gamma NULL: no actuator score. */
static void bank_step(const sfdi_consts *c, const sfdi_sample *in, const int *flagged,
                      const int *gated, const double *C_gamma, sfdi_bank *b, double *G,
                      double *T, double (*xps)[NMAX], double (*Pps)[NMAX * NMAX])
{
    const int n = in->n, L = c->L_bank;
    const int pos = (int)b->pos, seen = (int)b->seen;
    const int n_win = seen + 1 < L ? seen + 1 : L;
    int out[NCH], f, i, j, l, m;
    for (i = 0; i < NCH; i++) out[i] = flagged[i] || gated[i];
    for (f = 0; f < NCH; f++) {
        double *xp = xps[f], *Pp = Pps[f];
        double scale[NCH], Ri[NCH * NCH], e[NCH], S[NCH * NCH], Sinv[NCH * NCH];
        double K[NMAX * NCH], IKC[NMAX * NMAX], T1[NMAX * NMAX], KR[NMAX * NCH];
        double sums[NCH], glr[NCH], gmax = -INFINITY;
        int excl[NCH];
        if (in->first) {
            memcpy(xp, b->x[f], (size_t)n * sizeof(double));
            memcpy(Pp, b->P[f], (size_t)n * n * sizeof(double));
        } else {
            in->predict(in->ctx, b->x[f], b->P[f], xp, Pp);
        }
        for (i = 0; i < NCH; i++) {
            excl[i] = out[i] || i == f;
            scale[i] = excl[i] ? c->exclusion_scale : 1.0;
        }
        scaled_noise(in->R, scale, Ri);
        innovation(in->y, xp, in->wrap, e);
        for (i = 0; i < NCH; i++)
            if (excl[i]) e[i] = 0.0;
        /* base.gain: S = sym(C P- C' + R_i), K = P- C' S^-1 */
        for (i = 0; i < NCH; i++)
            for (j = 0; j < NCH; j++) S[i * NCH + j] = Pp[i * n + j] + Ri[i * NCH + j];
        sym(S, NCH);
        if (!chol_inv(S, Sinv, NCH, NULL)) {
            /* not positive definite (never with R positive definite): NaN, which the
             * finiteness check rejects as Python's NumericalError would */
            for (i = 0; i < NCH * NCH; i++) Sinv[i] = NAN;
        }
        for (i = 0; i < n; i++)
            for (j = 0; j < NCH; j++) {
                double acc = 0.0;
                for (l = 0; l < NCH; l++) acc += Pp[i * n + l] * Sinv[l * NCH + j];
                K[i * NCH + j] = acc;
            }
        for (i = 0; i < n; i++) {
            double acc = 0.0;
            for (l = 0; l < NCH; l++) acc += K[i * NCH + l] * e[l];
            b->x[f][i] = xp[i] + acc;
        }
        /* base.joseph_update: sym((I - K C) P- (I - K C)' + K R_i K') */
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++)
                IKC[i * n + j] = (i == j ? 1.0 : 0.0) - (j < NCH ? K[i * NCH + j] : 0.0);
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                double acc = 0.0;
                for (l = 0; l < n; l++) acc += IKC[i * n + l] * Pp[l * n + j];
                T1[i * n + j] = acc;
            }
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                double acc = 0.0;
                for (l = 0; l < n; l++) acc += T1[i * n + l] * IKC[j * n + l];
                b->P[f][i * n + j] = acc;
            }
        for (i = 0; i < n; i++)
            for (j = 0; j < NCH; j++) {
                double acc = 0.0;
                for (l = 0; l < NCH; l++) acc += K[i * NCH + l] * Ri[l * NCH + j];
                KR[i * NCH + j] = acc;
            }
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) {
                double acc = 0.0;
                for (l = 0; l < NCH; l++) acc += KR[i * NCH + l] * K[j * NCH + l];
                b->P[f][i * n + j] += acc;
            }
        sym(b->P[f], n);
        /* SensorBank.step's post_update (the aiding fusion) on the updated filter; the
         * window below takes this update's innovation, not the fusion's */
        if (in->post_update != NULL) in->post_update(in->post_ctx, b->x[f], b->P[f]);
        /* the normalised innovation window and its GLR per channel */
        for (i = 0; i < NCH; i++)
            b->z[f][pos][i] = excl[i] ? 0.0 : e[i] / sqrt(S[i * NCH + i]);
        for (i = 0; i < NCH; i++) {
            sums[i] = 0.0;
            glr[i] = -INFINITY;
        }
        for (m = 0; m < n_win; m++) {
            const int r = ((pos - m) % L + L) % L;
            for (i = 0; i < NCH; i++) {
                double g;
                sums[i] += b->z[f][r][i];
                g = sums[i] * sums[i] / (m + 1);
                if (g > glr[i]) glr[i] = g;
            }
        }
        for (i = 0; i < NCH; i++) {
            const double g = flagged[i] ? 0.0 : glr[i];
            if (g > gmax) gmax = g;
        }
        G[f] = gmax;
        T[f] = 0.0;
        if (C_gamma != NULL) {
            /* the actuator score on this filter's innovations */
            double CtS[3 * NCH], J[9];
            for (i = 0; i < 3; i++)
                for (j = 0; j < NCH; j++) {
                    double acc = 0.0;
                    for (l = 0; l < NCH; l++) acc += C_gamma[l * 3 + i] * Sinv[l * NCH + j];
                    CtS[i * NCH + j] = acc;
                }
            for (i = 0; i < 3; i++) {
                double acc = 0.0;
                for (l = 0; l < NCH; l++) acc += CtS[i * NCH + l] * e[l];
                b->Z[f][i] = in->change_rho * b->Z[f][i] + acc;
            }
            for (i = 0; i < 3; i++)
                for (j = 0; j < 3; j++) {
                    double acc = 0.0;
                    for (l = 0; l < NCH; l++) acc += CtS[i * NCH + l] * C_gamma[l * 3 + j];
                    J[i * 3 + j] = acc;
                }
            for (i = 0; i < 9; i++)
                b->V[f][i] = in->change_rho * in->change_rho * b->V[f][i] + J[i];
            sym(b->V[f], 3);
            T[f] = score_statistic(b->Z[f], b->V[f]);
        }
    }
    b->pos = (double)((pos + 1) % L);
    b->seen = (double)(seen + 1);
}

/* SensorBank.restart: every filter at (x, P), the windows cleared */
static void bank_restart(sfdi_bank *b, int n, const double *x, const double *P)
{
    int f;
    for (f = 0; f < NCH; f++) {
        memcpy(b->x[f], x, (size_t)n * sizeof(double));
        memcpy(b->P[f], P, (size_t)n * n * sizeof(double));
    }
    memset(b->z, 0, sizeof(b->z));
    memset(b->Z, 0, sizeof(b->Z));
    memset(b->V, 0, sizeof(b->V));
}

/* ---- DualEKF._sensor_step -------------------------------------------------------------- */

void sfdi_step(const sfdi_consts *c, const sfdi_state *s0, const sfdi_bank *b0,
               const sfdi_sample *in, double *x_pred, double *P_pred, double *eps,
               sfdi_state *s, sfdi_bank *b, sfdi_result *res)
{
    const int n = in->n;
    const int adapting = in->change && in->k < in->fast_end;
    const int actuator_alarm = in->change && in->change_stat >= in->change_threshold;
    double S_diag[NCH], G[NCH], T[NCH];
    double xps[NCH][NMAX], Pps[NCH][NMAX * NMAX];
    int excluded0[NCH], ok[NCH], has_bank = c->bank, i, j, l;
    decision d;
    res->explained = 0;
    /* the innovation variances with the actuator estimate's uncertainty:
     * diag(P-) + diag(R) + diag(C_dx P_gamma C_dx') */
    for (i = 0; i < NCH; i++) {
        double acc = 0.0;
        for (j = 0; j < 3; j++)
            for (l = 0; l < 3; l++)
                acc += in->C_dx[i * 3 + j] * in->P_gamma[j * 3 + l] * in->C_dx[i * 3 + l];
        S_diag[i] = P_pred[i * n + i] + in->R[i * NCH + i] + acc;
    }
    for (i = 0; i < NCH; i++) excluded0[i] = s0->flag[i] > 0.5 && s0->excluded[i] > 0.5;
    if (has_bank) {
        int gated[NCH];
        double sd[NCH], z[NCH];
        *b = *b0;
        if (in->change && in->k <= in->fast_end) {
            /* SensorBank.reset_scores: the actuator score restarts as the main filter's */
            memset(b->z, 0, sizeof(b->z));
            memset(b->Z, 0, sizeof(b->Z));
            memset(b->V, 0, sizeof(b->V));
        }
        /* SensorFDI.gated */
        normalised(eps, S_diag, sd, z);
        for (i = 0; i < NCH; i++) gated[i] = z[i] * z[i] > c->h_gate && !adapting;
        bank_step(c, in, excluded0, gated, in->change ? in->C_dx : NULL, b, G, T, xps, Pps);
        if (in->change) {
            for (i = 0; i < NCH; i++) ok[i] = T[i] < in->change_threshold;
            /* a sensor the bank isolates explains a change */
            res->explained = bank_candidate(c, G, ok, excluded0) >= 0;
        }
    }
    fdi_step(c, s0, in->y, eps, S_diag, in->k * c->Ts, in->C_dx, has_bank ? G : NULL,
             (has_bank && in->change) ? ok : NULL, adapting, actuator_alarm, s, &d);
    memcpy(eps, d.eps, sizeof(d.eps));
    res->restart = 0;
    for (i = 0; i < NCH; i++) {
        res->restart |= d.excluded[i] && !excluded0[i];
        res->explained |= d.alarms[i];
        res->R_scale[i] = d.R_scale[i];
    }
    if (has_bank) {
        /* SensorBank.hand_over */
        int newly = 0, n_new = 0, undated_new = 0, which = -1;
        for (i = 0; i < NCH; i++)
            if (d.excluded[i] && !excluded0[i]) {
                newly = 1;
                n_new++;
                which = i;
                undated_new |= d.undated[i];
            }
        if (newly) {
            if (n_new == 1 && undated_new) {
                memcpy(x_pred, xps[which], (size_t)n * sizeof(double));
                memcpy(P_pred, Pps[which], (size_t)n * n * sizeof(double));
                innovation(in->y, x_pred, in->wrap, eps);
                for (i = 0; i < NCH; i++)
                    if (d.R_scale[i] > 1.0) eps[i] = 0.0;
            }
            bank_restart(b, n, x_pred, P_pred);
        }
    }
}

void sfdi_outputs(const sfdi_state *s, int *fault, double *bias, double *detection_time)
{
    int i;
    for (i = 0; i < NCH; i++) {
        fault[i] = s->flag[i] > 0.5;
        bias[i] = s->bias[i];
    }
    *detection_time = s->t_det;
}

const char *sfdi_nonfinite(const sfdi_consts *c, const sfdi_state *s, const sfdi_bank *b,
                           int n)
{
    double sum = 0.0;
    int f, i, m;
    if (c->bank) {
        for (f = 0; f < NCH; f++) {
            for (i = 0; i < n; i++) sum += b->x[f][i];
            for (i = 0; i < n * n; i++) sum += b->P[f][i];
            for (m = 0; m < c->L_bank; m++)
                for (i = 0; i < NCH; i++) sum += b->z[f][m][i];
            for (i = 0; i < 3; i++) sum += b->Z[f][i];
            for (i = 0; i < 9; i++) sum += b->V[f][i];
        }
        if (!isfinite(sum)) return "bank_state";
        sum = 0.0;
    }
    for (m = 0; m < c->L; m++) {
        for (i = 0; i < NCH; i++) sum += s->zbuf[m][i];
        for (i = 0; i < 12; i++) sum += s->abuf[m][i];
    }
    for (i = 0; i < NCH; i++)
        sum += s->y_prev[i] + s->stuck[i] + s->flag[i] + s->quiet[i] + s->bias[i]
               + s->confirm[i] + s->excluded[i] + s->last_gate[i] + s->prev_gate[i];
    sum += s->pos + s->seen + s->t_det;
    return isfinite(sum) ? NULL : "sensor_state";
}
