/* The QP data of one MPC-NPL sample in compiled code (SPEC §1, §3, §4; docs/performance.md).
 *
 * One call computes what auvftc.controllers.mpc.MPCNPL.build_problem computes with numpy:
 *   1. the free trajectory y0 (N x 6): the discrete model F (one or more classical RK4 steps
 *      per sample, input, effectiveness and NED drift force held; SPEC §3) from x(k),
 *      plus the DMC offset;
 *   2. the Jacobians A = df/dx, B = df/dtau diag(gamma) at (x(k), u(k-1)) (SPEC §1) and their
 *      exact zero-order hold (Ad, Bd) = expm([[A, B], [0, 0]] Ts) by scaling and squaring with
 *      the same degree-10 Taylor polynomial as auvftc.model.dynamics.expm_small;
 *   3. the dynamic matrix G (6N x 3Nu) of step-response blocks S_{i-w+1} (SPEC §4 step 3);
 *   4. H = 2 (G' Qbar G + Rbar) and f = -2 G' Qbar (r_bar - y0) (SPEC §4 step 4).
 * The scalar expressions follow the Python code term by term and in the same order, so the
 * two paths differ only by the rounding of BLAS's sums (about 1e-16 relative).
 *
 * Pure C11, no Python, no BLAS: compiled with the system compiler, loaded with ctypes.
 */
#include <math.h>
#include <string.h>

/* the model (SPEC §1): the vehicle constants V_* (packed by auvftc.model.kernel.pack_vehicle),
 * auv_model_F (the discrete model F) and auv_jacobian_x (df/dx) */
#include "../../model/kernel/auv_dynamics.h"
/* auv_rollout_sensitivity: the prediction along a plan and its derivative (MPC-NPLT) */
#include "../../model/kernel/auv_sensitivity.h"

/* return codes (kernel/__init__.py, STATUS_*) */
enum { OK = 0, PREDICTION_NONFINITE = 1, LINEARIZATION_NONFINITE = 2, QP_NONFINITE = 3,
       EXPM_LARGE_NORM = 4 };

/* expm_small's limits: above this 1-norm the reference uses scipy (never at Ts = 0.2 s) */
#define EXPM_MAX_NORM 64.0
#define EXPM_TARGET 0.25
#define TAYLOR_DEGREE 10
#define NAUG 9 /* 6 states + 3 inputs */

static int all_finite(const double *a, int n)
{
    double acc = 0.0;
    int i;
    for (i = 0; i < n; i++) acc += a[i] * 0.0; /* NaN/inf anywhere make it NaN */
    return acc == 0.0;
}

/* C = A B for n x n row-major matrices (C distinct from A and B) */
static void matmul_sq(const double *A, const double *B, double *C, int n)
{
    int i, j, l;
    for (i = 0; i < n; i++) {
        double *ci = C + i * n;
        for (j = 0; j < n; j++) ci[j] = 0.0;
        for (l = 0; l < n; l++) {
            const double a = A[i * n + l];
            const double *bl = B + l * n;
            for (j = 0; j < n; j++) ci[j] += a * bl[j];
        }
    }
}

/* expm_small of the augmented 9 x 9 matrix Z (row-major), result in E */
static int expm9(const double *Z, double *E)
{
    double X[NAUG * NAUG], T[NAUG * NAUG];
    double norm = 0.0, scale;
    int i, j, s = 0, kk;
    for (j = 0; j < NAUG; j++) {
        double col = 0.0;
        for (i = 0; i < NAUG; i++) col += fabs(Z[i * NAUG + j]);
        if (col > norm || col != col) norm = col;
    }
    if (!isfinite(norm)) return LINEARIZATION_NONFINITE;
    if (norm > EXPM_MAX_NORM) return EXPM_LARGE_NORM;
    if (norm > EXPM_TARGET) {
        s = (int)ceil(log2(norm / EXPM_TARGET));
        if (s < 0) s = 0;
    }
    scale = pow(0.5, s);
    for (i = 0; i < NAUG * NAUG; i++) X[i] = Z[i] * scale;
    /* E = I + X / 10, then E = I + (X E) / k for k = 9 .. 1 (Horner) */
    for (i = 0; i < NAUG * NAUG; i++) E[i] = X[i] * (1.0 / TAYLOR_DEGREE);
    for (i = 0; i < NAUG; i++) E[i * NAUG + i] += 1.0;
    for (kk = TAYLOR_DEGREE - 1; kk >= 1; kk--) {
        const double inv = 1.0 / kk;
        matmul_sq(X, E, T, NAUG);
        for (i = 0; i < NAUG * NAUG; i++) E[i] = T[i] * inv;
        for (i = 0; i < NAUG; i++) E[i * NAUG + i] += 1.0;
    }
    for (kk = 0; kk < s; kk++) {
        matmul_sq(E, E, T, NAUG);
        memcpy(E, T, sizeof(T));
    }
    return OK;
}

/* A = df/dx (6 x 6) and B = df/dtau diag(gamma) (6 x 3), auvftc.model.dynamics.jacobians */
static void jacobians(const double *k, const double *x, const double *gam, const double *dc,
                      double *A, double *B)
{
    const double *mi = k + V_MI;
    int i, j;
    auv_jacobian_x(k, x, dc, 6, A);
    memset(B, 0, 18 * sizeof(double));
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) B[(3 + i) * 3 + j] = mi[3 * i + j] * gam[j];
}

/*
 * mpc_qp_data: H and f of the QP (SPEC §4 step 4) from the dynamic matrix G (6N x 3Nu,
 * column block w zero above row 6 w), the prediction y0 (6N) it is linearised around and
 * r_bar (6N). work: 6N x 3Nu + 6N doubles. Returns OK or QP_NONFINITE.
 */
int mpc_qp_data(int N, int Nu, const double *qh, int q_diag, const double *rbar2,
                const double *rb, const double *y0, const double *G, double *H, double *f,
                double *work)
{
    const int ny = 6 * N, nd = 3 * Nu;
    double *Gs = work, *es = work + ny * nd;
    int i, j, l, w;

    /* Gs = Qbar^1/2 G, es = Qbar^1/2 (r_bar - y0); H = 2 Gs'Gs + 2 Rbar, f = -2 Gs'es.
     *    Gs is stored transposed (work = Gs', 3Nu x 6N) so that the dot products of H and f
     *    run over contiguous memory. */
    if (q_diag) {
        for (i = 0; i < ny; i++) {
            const double qi = qh[7 * (i % 6)];
            for (l = 0; l < nd; l++) Gs[l * ny + i] = G[i * nd + l] * qi;
            es[i] = (rb[i] - y0[i]) * qi;
        }
    } else {
        for (i = 0; i < N; i++)
            for (j = 0; j < 6; j++) {
                double acc = 0.0;
                for (l = 0; l < nd; l++) {
                    double g = 0.0;
                    for (w = 0; w < 6; w++) g += qh[6 * j + w] * G[(6 * i + w) * nd + l];
                    Gs[l * ny + 6 * i + j] = g;
                }
                for (w = 0; w < 6; w++) acc += (rb[6 * i + w] - y0[6 * i + w]) * qh[6 * j + w];
                es[6 * i + j] = acc;
            }
    }
    for (j = 0; j < nd; j++) {
        /* column block w of G is zero above row 6 w */
        const int wj = j / 3;
        const double *gj = Gs + (size_t)j * ny;
        for (l = j; l < nd; l++) {
            const int r0 = 6 * (l / 3 > wj ? l / 3 : wj);
            const double *gl = Gs + (size_t)l * ny;
            double acc = 0.0;
            for (i = r0; i < ny; i++) acc += gj[i] * gl[i];
            H[j * nd + l] = 2.0 * acc + rbar2[j * nd + l];
            H[l * nd + j] = H[j * nd + l];
        }
        {
            double acc = 0.0;
            for (i = 6 * wj; i < ny; i++) acc += gj[i] * es[i];
            f[j] = -2.0 * acc;
        }
    }
    if (!all_finite(H, nd * nd) || !all_finite(f, nd)) return QP_NONFINITE;
    return OK;
}

/*
 * mpc_build: the QP data of one sample.
 *
 * veh    (24)      vehicle constants (V_*)
 * in     (21 + 6N) x (6), u(k-1) (3), gamma (3), d_c (3, NED), DMC offset (6), r_bar (N x 6)
 * qh     (36)      the symmetric square root of Q (6 x 6, row-major)
 * rbar2  (9 Nu^2)  2 Rbar (3Nu x 3Nu)
 * q_diag           1 if Qh is diagonal (then only its diagonal is used)
 * out: y0 (6N), Ad (36), Bd (18), G (6N x 3Nu), H (3Nu x 3Nu), f (3Nu), packed in this order
 * work (6N x 3Nu + 6N) scratch for (Qbar^1/2 G)' and Qbar^1/2 e
 * Returns OK or a STATUS code (the Python wrapper maps it to the fallback reason).
 */
int mpc_build(const double *veh, const double *in, const double *qh, const double *rbar2,
              int N, int Nu, int substeps, double Ts, int q_diag, double *out, double *work)
{
    const int ny = 6 * N, nd = 3 * Nu;
    const double *x = in, *u = in + 6, *gam = in + 9, *dc = in + 12, *dmc = in + 15;
    const double *rb = in + 21;
    double *y0 = out, *Ad = y0 + ny, *Bd = Ad + 36, *G = Bd + 18, *H = G + ny * nd;
    double *f = H + nd * nd;
    double A[36], B[18], Z[NAUG * NAUG], E[NAUG * NAUG], xs[6];
    int i, j, l, w, st;

    /* 1. free trajectory */
    memcpy(xs, x, sizeof(xs));
    for (i = 0; i < N; i++) {
        auv_model_F(veh, xs, u, gam, dc, Ts, substeps, 0, xs);   /* RK4, Ts / substeps */
        for (j = 0; j < 6; j++) y0[6 * i + j] = xs[j];
    }
    if (!all_finite(y0, ny)) return PREDICTION_NONFINITE;
    for (i = 0; i < N; i++)
        for (j = 0; j < 6; j++) y0[6 * i + j] += dmc[j];

    /* 2. linearisation and ZOH */
    jacobians(veh, x, gam, dc, A, B);
    memset(Z, 0, sizeof(Z));
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) Z[i * NAUG + j] = A[i * 6 + j] * Ts;
        for (j = 0; j < 3; j++) Z[i * NAUG + 6 + j] = B[i * 3 + j] * Ts;
    }
    st = expm9(Z, E);
    if (st != OK) return st;
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) Ad[i * 6 + j] = E[i * NAUG + j];
        for (j = 0; j < 3; j++) Bd[i * 3 + j] = E[i * NAUG + 6 + j];
    }
    if (!all_finite(Ad, 36) || !all_finite(Bd, 18)) return LINEARIZATION_NONFINITE;

    /* 3. G: impulse terms P_j = Ad^j Bd, running sum S_{j+1} = S_j + P_j written into the
     *    first column block, then copied down the block diagonals */
    memset(G, 0, (size_t)ny * nd * sizeof(double));
    {
        double P[18], Pn[18];
        memcpy(P, Bd, sizeof(P));
        for (i = 0; i < N; i++) {
            for (j = 0; j < 6; j++)
                for (l = 0; l < 3; l++)
                    G[(6 * i + j) * nd + l] = (i ? G[(6 * (i - 1) + j) * nd + l] : 0.0)
                                              + P[3 * j + l];
            if (i + 1 < N) {
                int a, b, c;
                for (a = 0; a < 6; a++)
                    for (b = 0; b < 3; b++) {
                        double acc = 0.0;
                        for (c = 0; c < 6; c++) acc += Ad[6 * a + c] * P[3 * c + b];
                        Pn[3 * a + b] = acc;
                    }
                memcpy(P, Pn, sizeof(P));
            }
        }
        for (w = 1; w < Nu; w++)
            for (i = 6 * w; i < ny; i++)
                for (l = 0; l < 3; l++) G[i * nd + 3 * w + l] = G[(i - 6 * w) * nd + l];
    }

    /* 4. H and f */
    return mpc_qp_data(N, Nu, qh, q_diag, rbar2, rb, y0, G, H, f, work);
}

/*
 * mpc_build_traj: the QP data of one MPC-NPLT linearisation (SPEC §4, "Linearisation along
 * the trajectory"): the model linearised along the prediction of the input plan U.
 *
 * in     (21 + 6N) as mpc_build's
 * U      (3 Nu)    the plan's inputs U_j = u(k-1) + sum_{l<=j} du_l, within the input limits
 * out: y0 (6N), Ad (36), Bd (18) (zero: no point linearisation), G (6N x 3Nu), H, f as
 *      mpc_build's
 * Y    (6N)      the nonlinear prediction of the plan (without the DMC offset)
 * work (6N x 3Nu + 6N + AUV_SENS_WORK(Nu))
 * G = dY/dU Itil (the plan's sensitivity to the increments: column block w sums the input
 * blocks j >= w), y0 = Y + DMC offset - G du_plan, so that y0 + G du is the linearised
 * prediction at du and equals the nonlinear one at du = du_plan.
 */
int mpc_build_traj(const double *veh, const double *in, const double *U, const double *qh,
                   const double *rbar2, int N, int Nu, int substeps, double Ts, int q_diag,
                   double *out, double *Y, double *work)
{
    const int ny = 6 * N, nd = 3 * Nu;
    const double *x = in, *u = in + 6, *gam = in + 9, *dc = in + 12, *dmc = in + 15;
    const double *rb = in + 21;
    double *y0 = out, *Ad = y0 + ny, *Bd = Ad + 36, *G = Bd + 18, *H = G + ny * nd;
    double *f = H + nd * nd;
    double du[3 * 64];
    int i, j, w;

    if (Nu > 64) return QP_NONFINITE;   /* the core's capacity (MPCRNN_MAX_NU) is 20 */
    memset(Ad, 0, 54 * sizeof(double));
    if (auv_rollout_sensitivity(veh, x, U, N, Nu, gam, dc, Ts, substeps, Y, G,
                                work + (size_t)ny * nd + ny))
        return PREDICTION_NONFINITE;
    /* dY/dU -> dY/d du: column block w += column block w + 1, from the last block back */
    for (i = 0; i < ny; i++)
        for (w = Nu - 2; w >= 0; w--)
            for (j = 0; j < 3; j++) {
                double *gi = G + (size_t)i * nd + 3 * w + j;
                gi[0] += gi[3];
            }
    for (j = 0; j < 3; j++) du[j] = U[j] - u[j];
    for (i = 3; i < nd; i++) du[i] = U[i] - U[i - 3];
    for (i = 0; i < ny; i++) {
        const double *gi = G + (size_t)i * nd;
        double acc = 0.0;
        for (j = 0; j < nd; j++) acc += gi[j] * du[j];
        y0[i] = Y[i] + dmc[i % 6] - acc;
    }
    if (!all_finite(y0, ny)) return PREDICTION_NONFINITE;
    return mpc_qp_data(N, Nu, qh, q_diag, rbar2, rb, y0, G, H, f, work);
}

/*
 * mpc_nl_cost: the MPC cost (thesis eq. 3.2) of the increments du (3Nu) with the nonlinear
 * prediction y (6N) plus the DMC offset dmc (6): sum_i |Qh (r_i - y_i - dmc)|^2 + du' Rbar du
 * (rbar2 = 2 Rbar). MPC-NPLPT's test of a new plan.
 */
double mpc_nl_cost(int N, int Nu, const double *qh, int q_diag, const double *rbar2,
                   const double *rb, const double *y, const double *dmc, const double *du)
{
    const int nd = 3 * Nu;
    double J = 0.0, Jr = 0.0;
    int i, j, w;
    for (i = 0; i < N; i++) {
        double e[6];
        for (j = 0; j < 6; j++) e[j] = rb[6 * i + j] - y[6 * i + j] - dmc[j];
        for (j = 0; j < 6; j++) {
            double acc = 0.0;
            if (q_diag)
                acc = qh[7 * j] * e[j];
            else
                for (w = 0; w < 6; w++) acc += qh[6 * j + w] * e[w];
            J += acc * acc;
        }
    }
    for (i = 0; i < nd; i++) {
        double acc = 0.0;
        for (j = 0; j < nd; j++) acc += rbar2[i * nd + j] * du[j];
        Jr += du[i] * acc;
    }
    return J + 0.5 * Jr;
}
