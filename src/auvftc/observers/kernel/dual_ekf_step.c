/* One sample of the dual EKF (thesis Algorithm 2, eq. 4.5-4.7, 4.11) in compiled code
 * (SPEC §3; docs/observers.md, docs/performance.md).
 *
 * dual_ekf_step computes what auvftc.observers.dual_ekf.DualEKF._compute computes with numpy
 * (the reference path, kept as the oracle), for every configuration without sensor FDI:
 *   1. the parameter time update gamma- = gamma and the state time update: A = df/dx,
 *      Bg = df/dgamma at (x_{k-1}, u(k-1), gamma-) (the drift-aware model's extra columns
 *      with n = 8, 9; the aiding fusion's gyro-heading bias, the last state with n = 7, 9,
 *      a random walk), and one block exponential giving phi = expm(Ts A), G_gamma (the
 *      ZOH of Bg) and, for the recurrent derivative, dphi_i = L_expm(Ts A, Ts dA_i) with
 *      dA_i = T . dx_{k-1}/dgamma_i (eq. 4.11) -- expm_small's algorithm (degree-10 Taylor
 *      polynomial in Horner form, scaling and squaring, the same s rule), on the block
 *      structure of the matrix instead of the dense (4n + 3) x (4n + 3) one;
 *      x- = F(x_{k-1}, u(k-1), gamma-) (RK4 or Euler with substeps),
 *      P- = (phi P phi' + Q_d) / lambda_x, dx-/dgamma = phi dx/dgamma + G_gamma (or, with
 *      sensitivity = "exact", Jx dx/dgamma + Jg with the exact Jacobians of F:
 *      flow_jacobians), dP-/dgamma;
 *   2. the innovation eps = y - C x- (heading wrapped), the state update (Joseph form);
 *   3. R_gamma (Re, or Re + C P- C' with weight_noise "full") and its inverse;
 *   4. forgetting of P_gamma (uniform, directional, change-triggered) with its eigenvalues
 *      clipped to [pw_min, pw_max]; the windowed score test of change-triggered forgetting;
 *   5. the parameter update (gamma clipped, Joseph form, eigenvalues clipped) and the
 *      posterior sensitivities (recurrent: eq. 4.6-4.7; static).
 * The expressions follow the Python code in the same order; the results differ only by the
 * rounding of BLAS's / LAPACK's sums and of the 3 x 3 symmetric eigensolver (cyclic Jacobi
 * here), about 1e-16 relative per sample (tests/test_fast_observer_plant.py: <= 1e-9 over
 * 1000 samples). C is the measurement matrix [I6, 0] throughout (never the Coriolis
 * matrix); products with it are taken as the row/column selections they are (exact).
 *
 * Pure C11, no Python, no BLAS: compiled with the system compiler (auvftc.clib), loaded with
 * ctypes by auvftc.observers.kernel.
 */
#include <math.h>
#include <string.h>

#define NMAX 9      /* state dimension: 6, or 8 with the drift augmentation; one more with
                       the gyro heading's bias of the aiding fusion (observers.aiding) */
/* the drift states (d_cx, d_cy at 6, 7) are there for n = 8, 9; the aiding bias state
 * (the last, n = 7, 9) is a random walk outside the model: its rows and columns of A, T
 * and Bg are zero, its x- is x (as the drift states') */
#define HAS_DRIFT(n) ((n) >= 8)
#define NY 6        /* measurements (y = C x + n, C = [I6, 0]) */
#define NG 3        /* effectiveness parameters gamma */
#define NDPHI 3     /* dphi_i blocks of the recurrent derivative */

/* expm_small's limits: above this 1-norm the reference uses scipy (never at Ts = 0.2 s) */
#define EXPM_MAX_NORM 64.0
#define EXPM_TARGET 0.25
#define TAYLOR_DEGREE 10
/* DualEKF._score_statistic: eigenvalues of V below this fraction of the largest are
 * directions without information (dropped from the pseudo-inverse) */
#define PINV_RTOL 1e-10

/* the model (SPEC §1): the vehicle constants V_* (packed by
 * auvftc.model.kernel.pack_vehicle), auv_model_F (the discrete model F, dynamics.integrate)
 * and auv_jacobian_x (df/dx, dynamics.jacobians) */
#include "../../model/kernel/auv_dynamics.h"
/* sym, eigh3, wrap_angle, chol_inv (shared with the standalone sensor FDI) */
#include "dekf_common.h"

/* the constant real configuration (auvftc.observers.kernel, C_*); C_THRESHOLD is the
 * change test's threshold in use (change_threshold, or change_loss_threshold with
 * change_direction "loss": dual_ekf_core.c pack_filter) */
enum { C_VEH = 0, C_QC = C_VEH + V_SIZE, C_R = C_QC + NMAX * NMAX, C_RE = C_R + NY * NY,
       C_TS = C_RE + NY * NY, C_LAMBDA_X, C_LAMBDA_W, C_EXC_REF, C_LAMBDA_SLOW,
       C_LAMBDA_FAST, C_RHO, C_THRESHOLD, C_RESET_VAR, C_PW_MIN, C_PW_MAX, C_GAMMA_MIN,
       C_GAMMA_MAX, C_SIZE };
/* the constant integer configuration (I_*) */
enum { I_N = 0, I_RECURRENT, I_FORGETTING, I_WEIGHT_FULL, I_EULER, I_SUBSTEPS, I_WRAP,
       I_HOLD, I_EXACT, I_LOSS, I_SIZE };
enum { FORGET_UNIFORM = 0, FORGET_DIRECTIONAL = 1, FORGET_CHANGE = 2 };

/* return codes (auvftc.observers.kernel, STATUS_*) */
enum { OK = 0, EXPM_NONFINITE = 1, EXPM_LARGE_NORM = 2, S_NOT_PD = 3, R_GAMMA_NOT_PD = 4,
       S_GAMMA_NOT_PD = 5 };

/* ---- small dense linear algebra (row-major) ------------------------------------------ */

/* C (m x p) = A (m x k) B (k x p) */
static void mm(const double *A, const double *B, double *C, int m, int k, int p)
{
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < p; j++) {
            double acc = 0.0;
            for (l = 0; l < k; l++) acc += A[i * k + l] * B[l * p + j];
            C[i * p + j] = acc;
        }
}

/* C (m x p) = A (m x k) B', B (p x k) */
static void mmt(const double *A, const double *B, double *C, int m, int k, int p)
{
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < p; j++) {
            double acc = 0.0;
            for (l = 0; l < k; l++) acc += A[i * k + l] * B[j * k + l];
            C[i * p + j] = acc;
        }
}

/* C (m x p) = A' B, A (k x m), B (k x p) */
static void mtm(const double *A, const double *B, double *C, int m, int k, int p)
{
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < p; j++) {
            double acc = 0.0;
            for (l = 0; l < k; l++) acc += A[l * m + i] * B[l * p + j];
            C[i * p + j] = acc;
        }
}

/* dual_ekf._clip_eig: P (3 x 3) symmetrised, its eigenvalues clipped to [lo, hi] */
static void clip_eig(double *P, double lo, double hi)
{
    double ev[3], V[9];
    int i, j, l;
    sym(P, 3);
    eigh3(P, ev, V);
    if (ev[0] >= lo && ev[2] <= hi) return;
    for (i = 0; i < 3; i++) ev[i] = ev[i] < lo ? lo : (ev[i] > hi ? hi : ev[i]);
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            double a = 0.0;
            for (l = 0; l < 3; l++) a += (V[3 * i + l] * ev[l]) * V[3 * j + l];
            P[3 * i + j] = a;
        }
    sym(P, 3);
}

/* ---- the block exponential ------------------------------------------------------------ */

/* A matrix of the block form of DualEKF._discretize (order n (1 + nd) + 3):
 *   [[A, D_1 .. D_nd, B], [0, A, 0 .., 0], .., [0, .., A, 0], [0, .., 0, c I3]]
 * (nd = 3 for the recurrent derivative, 0 for the static one); sums and products of such
 * matrices keep the form, so only A, D_i, B and c are stored. */
typedef struct {
    double A[NMAX * NMAX], D[NDPHI][NMAX * NMAX], B[NMAX * NG], c;
} Block;

/* R = X Y: A = Xa Ya, D_i = Xa Y_Di + X_Di Ya, B = Xa Yb + Xb Yc, c = Xc Yc */
static void block_mul(const Block *X, const Block *Y, Block *R, int n, int nd)
{
    double T[NMAX * NMAX];
    int i, j, l;
    mm(X->A, Y->A, R->A, n, n, n);
    for (i = 0; i < nd; i++) {
        mm(X->A, Y->D[i], R->D[i], n, n, n);
        mm(X->D[i], Y->A, T, n, n, n);
        for (j = 0; j < n * n; j++) R->D[i][j] += T[j];
    }
    for (i = 0; i < n; i++)
        for (j = 0; j < NG; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += X->A[i * n + l] * Y->B[l * NG + j];
            R->B[i * NG + j] = acc + X->B[i * NG + j] * Y->c;
        }
    R->c = X->c * Y->c;
}

/* E = I + M * f (the Horner step of expm_small; M's blocks scaled, the identity added) */
static void block_eye_plus(const Block *M, double f, Block *E, int n, int nd)
{
    int i, j;
    for (j = 0; j < n * n; j++) E->A[j] = M->A[j] * f;
    for (i = 0; i < n; i++) E->A[i * n + i] += 1.0;
    for (i = 0; i < nd; i++)
        for (j = 0; j < n * n; j++) E->D[i][j] = M->D[i][j] * f;
    for (j = 0; j < n * NG; j++) E->B[j] = M->B[j] * f;
    E->c = 1.0 + M->c * f;
}

/* dynamics.expm_small of the block matrix Z (in place: Z becomes expm(Z)) */
static int block_expm(Block *Z, int n, int nd)
{
    Block X, E, T;
    double norm = 0.0, scale;
    int i, j, b, s = 0, k;
    /* 1-norm: the largest column sum of |Z| (column blocks: A; D_b over A; B over c I) */
    for (j = 0; j < n; j++) {
        double col = 0.0;
        for (i = 0; i < n; i++) col += fabs(Z->A[i * n + j]);
        if (col > norm || col != col) norm = col;
        for (b = 0; b < nd; b++) {
            double cb = 0.0;
            for (i = 0; i < n; i++) cb += fabs(Z->D[b][i * n + j]);
            for (i = 0; i < n; i++) cb += fabs(Z->A[i * n + j]);
            if (cb > norm || cb != cb) norm = cb;
        }
    }
    for (j = 0; j < NG; j++) {
        double col = 0.0;
        for (i = 0; i < n; i++) col += fabs(Z->B[i * NG + j]);
        col += fabs(Z->c);
        if (col > norm || col != col) norm = col;
    }
    if (!isfinite(norm)) return EXPM_NONFINITE;
    if (norm > EXPM_MAX_NORM) return EXPM_LARGE_NORM;
    if (norm > EXPM_TARGET) {
        s = (int)ceil(log2(norm / EXPM_TARGET));
        if (s < 0) s = 0;
    }
    scale = pow(0.5, s);
    for (j = 0; j < n * n; j++) X.A[j] = Z->A[j] * scale;
    for (b = 0; b < nd; b++)
        for (j = 0; j < n * n; j++) X.D[b][j] = Z->D[b][j] * scale;
    for (j = 0; j < n * NG; j++) X.B[j] = Z->B[j] * scale;
    X.c = Z->c * scale;
    /* E = I + X / 10, then E = I + (X E) / k for k = 9 .. 1 */
    block_eye_plus(&X, 1.0 / TAYLOR_DEGREE, &E, n, nd);
    for (k = TAYLOR_DEGREE - 1; k >= 1; k--) {
        block_mul(&X, &E, &T, n, nd);
        block_eye_plus(&T, 1.0 / k, &E, n, nd);
    }
    for (k = 0; k < s; k++) {
        block_mul(&E, &E, &T, n, nd);
        E = T;
    }
    *Z = E;
    return OK;
}

/* ---- the model (auvftc.model.dynamics; the drift-aware augmentation of dual_ekf) ------ */

/* DualEKF._jacobian: A = df/dx (n x n) and Bg = df/dgamma (n x 3) (dynamics.jacobians,
 * plus the drift columns M^-1 J(psi)^T[:, :2] with the drift states; an aiding bias state
 * has zero rows and columns) */
static void jacobian(const double *k, const double *x, const double *tau, const double *dc,
                     int n, double *A, double *Bg)
{
    const double c = cos(x[2]), s = sin(x[2]);
    const double *mi = k + V_MI;
    int i, j;
    auv_jacobian_x(k, x, dc, n, A);
    if (HAS_DRIFT(n))
        for (i = 0; i < 3; i++) {
            /* M^-1 [[c, s], [-s, c], [0, 0]] */
            A[(3 + i) * n + 6] = mi[3 * i] * c + mi[3 * i + 1] * -s + mi[3 * i + 2] * 0.0;
            A[(3 + i) * n + 7] = mi[3 * i] * s + mi[3 * i + 1] * c + mi[3 * i + 2] * 0.0;
        }
    memset(Bg, 0, (size_t)n * NG * sizeof(double));
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) Bg[(3 + i) * NG + j] = mi[3 * i + j] * tau[j];
}

/* DualEKF._hessian: T[(i n + j) n + l] = d2 f_i / dx_j dx_l (dynamics.hessian_x, plus the
 * mixed psi / drift terms with the drift states) */
static void hessian(const double *k, const double *x, const double *dc, int n, double *T)
{
    const double psi = x[2], u = x[3], v = x[4];
    const double c = cos(psi), s = sin(psi);
    const double m11 = k[V_M11], m22 = k[V_M22], m23 = k[V_M23];
    const double *mi = k + V_MI, *dq = k + V_DQ;
    double d2n[27], d2f[3];
    int a, b, j, l;
#define TT(i, j, l) T[((i) * n + (j)) * n + (l)]
    memset(T, 0, (size_t)n * n * n * sizeof(double));
    TT(0, 2, 2) = -c * u + s * v;
    TT(0, 2, 3) = TT(0, 3, 2) = -s;
    TT(0, 2, 4) = TT(0, 4, 2) = -c;
    TT(1, 2, 2) = -s * u - c * v;
    TT(1, 2, 3) = TT(1, 3, 2) = c;
    TT(1, 2, 4) = TT(1, 4, 2) = -s;
    memset(d2n, 0, sizeof(d2n));
    d2n[0 * 9 + 1 * 3 + 2] = d2n[0 * 9 + 2 * 3 + 1] = -m22;
    d2n[0 * 9 + 2 * 3 + 2] = -2.0 * m23;
    d2n[1 * 9 + 0 * 3 + 2] = d2n[1 * 9 + 2 * 3 + 0] = m11;
    d2n[2 * 9 + 0 * 3 + 1] = d2n[2 * 9 + 1 * 3 + 0] = m22 - m11;
    d2n[2 * 9 + 0 * 3 + 2] = d2n[2 * 9 + 2 * 3 + 0] = m23;
    for (a = 0; a < 3; a++) {
        const double nu = x[3 + a];
        const double sign = (nu > 0.0) - (nu < 0.0);
        d2n[a * 9 + a * 3 + a] += 2.0 * dq[a] * sign;
    }
    for (a = 0; a < 3; a++)
        for (j = 0; j < 3; j++)
            for (l = 0; l < 3; l++) {
                double acc = 0.0;
                for (b = 0; b < 3; b++) acc += mi[3 * a + b] * d2n[b * 9 + j * 3 + l];
                TT(3 + a, 3 + j, 3 + l) = -acc;
            }
    d2f[0] = -(c * dc[0] + s * dc[1]);
    d2f[1] = -(-s * dc[0] + c * dc[1]);
    d2f[2] = 0.0;
    for (a = 0; a < 3; a++) {
        double acc = 0.0;
        for (b = 0; b < 3; b++) acc += mi[3 * a + b] * d2f[b];
        TT(3 + a, 2, 2) = acc;
        if (HAS_DRIFT(n)) {
            /* M^-1 [[-s, c], [-c, -s], [0, 0]]: d2f / dpsi dd */
            const double m6 = mi[3 * a] * -s + mi[3 * a + 1] * -c + mi[3 * a + 2] * 0.0;
            const double m7 = mi[3 * a] * c + mi[3 * a + 1] * -s + mi[3 * a + 2] * 0.0;
            TT(3 + a, 2, 6) = TT(3 + a, 6, 2) = m6;
            TT(3 + a, 2, 7) = TT(3 + a, 7, 2) = m7;
        }
    }
#undef TT
}

/* DualEKF._flow_jacobians: the exact Jacobians Jx = dF/dx (n x n) and Jg = dF/dgamma
 * (n x 3) of the discrete model F (RK4 or Euler with `substeps` steps of h = Ts /
 * substeps, as auv_model_F), by forward-mode differentiation through its stages:
 * each stage's derivative is A(X_i) S_i (+ Bg for gamma), with A, Bg = jacobian() at the
 * stage's state, and S_i the stage state's derivative, combined with the RK4 weights.
 * The stage states are formed as the Python code forms them (X + (c h) k_i, the drift
 * and bias states constant: their rows of f are zero), so the expressions and their order
 * are those of _flow_jacobians; only the matrix products' sums round differently from
 * numpy's (about 1e-16 relative). sensitivity = "exact" (docs/spec.md §3.4). */
static void flow_jacobians(const double *k, const double *x, const double *tau,
                           const double *gam, double Ts, int substeps, int euler, int n,
                           double *Jx, double *Jg)
{
    static const double C_STAGE[3] = {0.5, 0.5, 1.0};
    const double h = Ts / substeps;
    double X[NMAX], Xi[NMAX], Sxi[NMAX * NMAX], Sgi[NMAX * NG];
    double A[NMAX * NMAX], Bg[NMAX * NG], dc[3], f6[6];
    double ks[4][NMAX], dxs[4][NMAX * NMAX], dgs[4][NMAX * NG];
    int st, stage, i, j;
    memcpy(X, x, (size_t)n * sizeof(double));
    memset(Jx, 0, (size_t)n * n * sizeof(double));
    for (i = 0; i < n; i++) Jx[i * n + i] = 1.0;
    memset(Jg, 0, (size_t)n * NG * sizeof(double));
    for (st = 0; st < substeps; st++) {
        const int stages = euler ? 1 : 4;
        memcpy(Xi, X, (size_t)n * sizeof(double));
        memcpy(Sxi, Jx, (size_t)n * n * sizeof(double));
        memcpy(Sgi, Jg, (size_t)n * NG * sizeof(double));
        for (stage = 0; stage < stages; stage++) {
            /* DualEKF._d_c and _f at the stage's state */
            dc[0] = HAS_DRIFT(n) ? Xi[6] : 0.0;
            dc[1] = HAS_DRIFT(n) ? Xi[7] : 0.0;
            dc[2] = 0.0;
            jacobian(k, Xi, tau, dc, n, A, Bg);
            auv_f_model(k, Xi, tau, gam, dc, f6);
            for (i = 0; i < n; i++) ks[stage][i] = i < 6 ? f6[i] : 0.0;
            mm(A, Sxi, dxs[stage], n, n, n);                 /* A S_x */
            mm(A, Sgi, dgs[stage], n, n, NG);                /* A S_gamma + Bg */
            for (i = 0; i < n * NG; i++) dgs[stage][i] += Bg[i];
            if (euler || stage == 3) continue;
            {
                const double ch = C_STAGE[stage] * h;
                for (i = 0; i < n; i++) Xi[i] = X[i] + ch * ks[stage][i];
                for (i = 0; i < n * n; i++) Sxi[i] = Jx[i] + ch * dxs[stage][i];
                for (i = 0; i < n * NG; i++) Sgi[i] = Jg[i] + ch * dgs[stage][i];
            }
        }
        if (euler) {
            for (i = 0; i < n * n; i++) Jx[i] = Jx[i] + h * dxs[0][i];
            for (i = 0; i < n * NG; i++) Jg[i] = Jg[i] + h * dgs[0][i];
            for (i = 0; i < n; i++) X[i] = X[i] + h * ks[0][i];
            continue;
        }
        {
            const double w = h / 6.0;
            for (i = 0; i < n; i++)
                X[i] = X[i] + w * (ks[0][i] + 2.0 * ks[1][i] + 2.0 * ks[2][i] + ks[3][i]);
            for (j = 0; j < n * n; j++)
                Jx[j] = Jx[j] + w * (dxs[0][j] + 2.0 * dxs[1][j] + 2.0 * dxs[2][j]
                                     + dxs[3][j]);
            for (j = 0; j < n * NG; j++)
                Jg[j] = Jg[j] + w * (dgs[0][j] + 2.0 * dgs[1][j] + 2.0 * dgs[2][j]
                                     + dgs[3][j]);
        }
    }
}

/* ---- one sample ----------------------------------------------------------------------- */

/* the state's layout (auvftc.observers.kernel.Layout): x, P, gamma, P_gamma, dx/dgamma,
 * dP/dgamma, change_Z, change_V */
typedef struct {
    int x, P, gamma, Pg, dx, dP, Z, V, size;
} Layout;

static Layout layout(int n)
{
    Layout L;
    L.x = 0;
    L.P = L.x + n;
    L.gamma = L.P + n * n;
    L.Pg = L.gamma + NG;
    L.dx = L.Pg + NG * NG;
    L.dP = L.dx + n * NG;
    L.Z = L.dP + NG * n * n;
    L.V = L.Z + NG;
    L.size = L.V + NG * NG;
    return L;
}

/* gain of the parameter filter (base.gain with C_gamma): S = C_gamma P_gamma C_gamma' +
 * R_gamma (6 x 6), PCt = P_gamma C_gamma' (3 x 6), S^-1; 0 if S is not positive definite */
static int gain_gamma(const double *Pg, const double *Cg, const double *Rg, double *PCt,
                      double *Sinv)
{
    double S[NY * NY];
    int i;
    mmt(Pg, Cg, PCt, NG, NG, NY);
    mm(Cg, PCt, S, NY, NG, NY);
    for (i = 0; i < NY * NY; i++) S[i] += Rg[i];
    sym(S, NY);
    return chol_inv(S, Sinv, NY, NULL);
}

/* P- = sym(phi P phi' + Q_d) / lambda_x (DualEKF._predict_state; the bank's filters of
 * sensor FDI take the same with their own P, sensor_bank's `predict`) */
static void propagate_covariance(const double *phi, const double *Qd, const double *P, int n,
                                 double inv_lx, double *Pp)
{
    double T1[NMAX * NMAX];
    int i;
    mm(phi, P, T1, n, n, n);
    mmt(T1, phi, Pp, n, n, n);
    for (i = 0; i < n * n; i++) Pp[i] += Qd[i];
    sym(Pp, n);
    for (i = 0; i < n * n; i++) Pp[i] *= inv_lx;
}

/* sensor_fdi.loss_statistic: T_loss = max_{delta <= 0} (2 delta' Z - delta' V delta) for
 * Z (3), V (3 x 3, symmetric): the largest Z_S' V_SS^+ Z_S over the faces S of the orthant
 * (LOSS_FACES, in its order: {0}, {1}, {2}, {0,1}, {0,2}, {1,2}, {0,1,2}) whose maximiser
 * delta_S = V_SS^+ Z_S is <= 0, 0 if none. V_SS is taken as the 3 x 3 matrix with the rows
 * and columns outside S zero: eigh3 leaves those exactly zero (a Jacobi rotation of a
 * zero off-diagonal entry is skipped), so their eigenvalues 0 are dropped and the others
 * and their eigenvectors are V_SS's; the pseudo-inverse drops eigenvalues below
 * PINV_RTOL of the largest, as the score statistic does. */
static double loss_statistic(const double *Z, const double *V)
{
    static const int FACES[7] = {1, 2, 4, 3, 5, 6, 7};     /* bit i: component i free */
    double best = 0.0;
    int f, i, j, l;
    for (f = 0; f < 7; f++) {
        const int m = FACES[f];
        double M[9], ev[3], U[9], delta[3] = {0.0, 0.0, 0.0}, value = 0.0;
        int feasible = 1;
        for (i = 0; i < NG; i++)
            for (j = 0; j < NG; j++)
                M[i * NG + j] = ((m >> i) & 1) && ((m >> j) & 1) ? V[i * NG + j] : 0.0;
        eigh3(M, ev, U);
        if (!(ev[2] > 0.0)) continue;            /* no information: delta = 0, value 0 */
        for (j = 0; j < NG; j++) {
            double z = 0.0;
            if (!(ev[j] > PINV_RTOL * ev[2])) continue;
            for (l = 0; l < NG; l++) z += U[l * NG + j] * ((m >> l) & 1 ? Z[l] : 0.0);
            value += z * z / ev[j];
            for (l = 0; l < NG; l++) delta[l] += U[l * NG + j] * (z / ev[j]);
        }
        for (i = 0; i < NG; i++)
            if ((m >> i) & 1 && !(delta[i] <= 0.0)) feasible = 0;
        if (value > best && feasible) best = value;
    }
    return best;
}

/* the zero window sums of a restarted change test */
static const double ZERO9[9] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};

/* the prediction of one sample as dual_ekf_predict hands it out (NMAX-sized slots, the
 * matrices with row stride n): x-, P-, dx-/dgamma, the three dP-/dgamma_i, phi, Q_d, and
 * the innovation eps = y - C x- (heading wrapped) */
enum { PR_XP = 0, PR_PP = PR_XP + NMAX, PR_DXP = PR_PP + NMAX * NMAX,
       PR_DPP = PR_DXP + NMAX * NG, PR_PHI = PR_DPP + NDPHI * NMAX * NMAX,
       PR_QD = PR_PHI + NMAX * NMAX, PR_EPS = PR_QD + NMAX * NMAX, PR_SIZE = PR_EPS + NY };

/* steps 1-2 of a sample (DualEKF._compute_filter up to the innovation): the time updates
 * and eps; phi_out, Qd_out (may be NULL) receive phi and Q_d (not written at sample 0) */
static int predict(const double *cfg, const int *icfg, const double *in, double *xp,
                   double *Pp, double *dxp, double *dPp, double *phi_out, double *Qd_out,
                   double *eps)
{
    const int n = icfg[I_N], recurrent = icfg[I_RECURRENT];
    const Layout L = layout(n);
    const double *veh = cfg + C_VEH, *Qc = cfg + C_QC;
    const double Ts = cfg[C_TS], inv_lx = 1.0 / cfg[C_LAMBDA_X];
    const double *x0 = in + L.x, *P0 = in + L.P, *g0 = in + L.gamma;
    const double *dx0 = in + L.dx, *dP0 = in + L.dP;
    const double *y = in + L.size, *u = y + NY;
    const int first = u[NG + 2] != 0.0;
    const int nd = recurrent ? NDPHI : 0;
    double dc[3] = {0.0, 0.0, 0.0};
    double T1[NMAX * NMAX], T2[NMAX * NMAX];
    int i, j, l, g;

    if (HAS_DRIFT(n)) {
        dc[0] = x0[6];
        dc[1] = x0[7];
    }

    /* 1. time updates (parameter: gamma- = gamma; state: Algorithm 2, eq. 4.5, 4.11) */
    if (first) {
        memcpy(xp, x0, (size_t)n * sizeof(double));
        memcpy(Pp, P0, (size_t)n * n * sizeof(double));
        memset(dxp, 0, (size_t)n * NG * sizeof(double));
    } else {
        Block Z;
        double A[NMAX * NMAX], Bg[NMAX * NG], Qd[NMAX * NMAX], xF[6];
        const double *phi, *Gg;
        int st;
        jacobian(veh, x0, u, dc, n, A, Bg);
        for (i = 0; i < n * n; i++) Z.A[i] = A[i] * Ts;
        for (i = 0; i < n * NG; i++) Z.B[i] = Bg[i] * Ts;
        Z.c = 0.0;
        if (recurrent) {
            double T[NMAX * NMAX * NMAX];
            hessian(veh, x0, dc, n, T);
            for (g = 0; g < NG; g++)
                for (i = 0; i < n * n; i++) {
                    double acc = 0.0;
                    for (l = 0; l < n; l++) acc += T[i * n + l] * dx0[l * NG + g];
                    Z.D[g][i] = acc * Ts;           /* Ts dA_g, dA = T . dx/dgamma */
                }
        }
        st = block_expm(&Z, n, nd);
        if (st != OK) return st;
        phi = Z.A;
        Gg = Z.B;
        if (phi_out) memcpy(phi_out, phi, (size_t)n * n * sizeof(double));
        /* _predict_state: Q_d = (phi Q_c phi' + Q_c) Ts / 2, x- = F(...),
         * P- = sym(phi P phi' + Q_d) / lambda_x */
        mm(phi, Qc, T1, n, n, n);
        mmt(T1, phi, Qd, n, n, n);
        for (i = 0; i < n * n; i++) Qd[i] = (Qd[i] + Qc[i]) * (0.5 * Ts);
        if (Qd_out) memcpy(Qd_out, Qd, (size_t)n * n * sizeof(double));
        auv_model_F(veh, x0, u, g0, dc, Ts, icfg[I_SUBSTEPS], icfg[I_EULER], xF);
        for (i = 0; i < 6; i++) xp[i] = xF[i];
        for (i = 6; i < n; i++) xp[i] = x0[i];
        propagate_covariance(phi, Qd, P0, n, inv_lx, Pp);
        /* _predict_sensitivity: dx-/dgamma = phi dx/dgamma + G_gamma ("zoh"), or with
         * the exact Jacobians of F in place of (phi, G_gamma) ("exact") */
        if (icfg[I_EXACT]) {
            double Jx[NMAX * NMAX], Jg[NMAX * NG];
            flow_jacobians(veh, x0, u, g0, Ts, icfg[I_SUBSTEPS], icfg[I_EULER], n, Jx, Jg);
            mm(Jx, dx0, dxp, n, n, NG);
            for (i = 0; i < n * NG; i++) dxp[i] += Jg[i];
        } else {
            mm(phi, dx0, dxp, n, n, NG);
            for (i = 0; i < n * NG; i++) dxp[i] += Gg[i];
        }
        /* _predict_covariance_sensitivity: dP-/dgamma_i */
        if (recurrent) {
            double PphiT[NMAX * NMAX], QphiT[NMAX * NMAX], a[NMAX * NMAX], q[NMAX * NMAX];
            mmt(P0, phi, PphiT, n, n, n);
            mmt(Qc, phi, QphiT, n, n, n);
            for (g = 0; g < NG; g++) {
                mm(Z.D[g], PphiT, a, n, n, n);
                mm(Z.D[g], QphiT, q, n, n, n);
                mm(phi, dP0 + g * n * n, T1, n, n, n);
                mmt(T1, phi, T2, n, n, n);
                for (i = 0; i < n; i++)
                    for (j = 0; j < n; j++)
                        dPp[g * NMAX * NMAX + i * n + j] =
                            (a[i * n + j] + a[j * n + i] + T2[i * n + j]
                             + (q[i * n + j] + q[j * n + i]) * (0.5 * Ts)) * inv_lx;
            }
        }
    }

    /* 2. the shared innovation eps = y - C x- */
    for (i = 0; i < NY; i++) eps[i] = y[i] - xp[i];
    if (icfg[I_WRAP]) eps[2] = wrap_angle(eps[2]);

    return OK;
}

/* steps 3-9 of a sample (DualEKF._compute_filter from the measurement updates on) on the
 * prediction (xp, Pp, dxp, dPp) and innovation eps, with the measurement noise R and Re
 * (6 x 6: the settings', or scaled for the channels sensor FDI excludes);
 * explained: no change detection this sample; restart: the change test's window sums
 * restart from zero (DualEKF._change_test's two arguments) */
static int update(const double *cfg, const int *icfg, const double *in, const double *xp,
                  const double *Pp, const double *dxp, const double *dPp, const double *eps,
                  const double *R, const double *Re, int explained, int restart, double *out)
{
    const int n = icfg[I_N], recurrent = icfg[I_RECURRENT], forgetting = icfg[I_FORGETTING];
    const Layout L = layout(n);
    const double *g0 = in + L.gamma, *Pg0 = in + L.Pg;
    const double *dP0 = in + L.dP, *Z0 = in + L.Z, *V0 = in + L.V;
    const double *y = in + L.size, *u = y + NY;
    const double k = u[NG], fast_end_in = u[NG + 1];
    const int first = u[NG + 2] != 0.0;
    double *xn = out + L.x, *Pn = out + L.P, *gn = out + L.gamma, *Pgn = out + L.Pg;
    double *dxn = out + L.dx, *dPn = out + L.dP, *Zn = out + L.Z, *Vn = out + L.V;
    double *tail = out + L.size;
    double Sinv[NY * NY], Kx[NMAX * NY], IKC[NMAX * NMAX];
    double Cg[NY * NG], Rg[NY * NY], Rginv[NY * NY], Pgp[NG * NG];
    double T1[NMAX * NMAX];
    double fast_end = fast_end_in, change_stat = 0.0, adapting = 0.0, logdet = 0.0;
    int i, j, l, g;

    /* 3. state filter measurement update: S = C P- C' + R, Kx = P- C' S^-1, Joseph form */
    {
        double S[NY * NY], KR[NMAX * NY];
        for (i = 0; i < NY; i++)
            for (j = 0; j < NY; j++) S[i * NY + j] = Pp[i * n + j] + R[i * NY + j];
        sym(S, NY);
        if (!chol_inv(S, Sinv, NY, &logdet)) return S_NOT_PD;
        for (i = 0; i < n; i++)
            for (j = 0; j < NY; j++) {
                double acc = 0.0;
                for (l = 0; l < NY; l++) acc += Pp[i * n + l] * Sinv[l * NY + j];
                Kx[i * NY + j] = acc;
            }
        for (i = 0; i < n; i++) {
            double acc = 0.0;
            for (l = 0; l < NY; l++) acc += Kx[i * NY + l] * eps[l];
            xn[i] = xp[i] + acc;
        }
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++)
                IKC[i * n + j] = (i == j ? 1.0 : 0.0) - (j < NY ? Kx[i * NY + j] : 0.0);
        mm(IKC, Pp, T1, n, n, n);
        mmt(T1, IKC, Pn, n, n, n);
        mm(Kx, R, KR, n, NY, NY);
        mmt(KR, Kx, T1, n, NY, n);
        for (i = 0; i < n * n; i++) Pn[i] += T1[i];
        sym(Pn, n);

        /* 4. R_gamma = Re (+ S - R, "full") and its inverse (_parameter_noise) */
        for (i = 0; i < NY * NY; i++)
            Rg[i] = Re[i] + (icfg[I_WEIGHT_FULL] ? S[i] - R[i] : 0.0);
        sym(Rg, NY);
        if (!chol_inv(Rg, Rginv, NY, NULL)) return R_GAMMA_NOT_PD;
    }
    /* C_gamma = C dx-/dgamma */
    memcpy(Cg, dxp, sizeof(Cg));

    /* 5. parameter filter time update: forgetting (_forget) */
    memcpy(Pgp, Pg0, sizeof(Pgp));
    if (!first) {
        double lam = cfg[C_LAMBDA_W];
        if (forgetting == FORGET_CHANGE)
            lam = k < fast_end_in ? cfg[C_LAMBDA_FAST] : cfg[C_LAMBDA_SLOW];
        if (lam < 1.0) {
            if (forgetting == FORGET_UNIFORM) {
                for (i = 0; i < NG * NG; i++) Pgp[i] = Pg0[i] / lam;
            } else {
                double Ps[9], ev[3], V[9], Lf[9], G[NY * NG], GR[NG * NY], Mx[9], mu[3];
                double U[9], LU[9], w[3];
                memcpy(Ps, Pg0, sizeof(Ps));
                sym(Ps, NG);
                eigh3(Ps, ev, V);                       /* P_gamma = L L' */
                for (i = 0; i < NG; i++)
                    for (j = 0; j < NG; j++)
                        Lf[i * NG + j] = V[i * NG + j]
                                         * sqrt(ev[j] > cfg[C_PW_MIN] ? ev[j] : cfg[C_PW_MIN]);
                mm(Cg, Lf, G, NY, NG, NG);
                mtm(G, Rginv, GR, NG, NY, NY);
                mm(GR, G, Mx, NG, NY, NG);
                sym(Mx, NG);
                eigh3(Mx, mu, U);
                for (i = 0; i < NG; i++) {
                    const double m = mu[i] > 0.0 ? mu[i] : 0.0;
                    w[i] = 1.0 + (1.0 / lam - 1.0) * (m / (m + cfg[C_EXC_REF]));
                }
                mm(Lf, U, LU, NG, NG, NG);
                for (i = 0; i < NG; i++)
                    for (j = 0; j < NG; j++) {
                        double acc = 0.0;
                        for (l = 0; l < NG; l++) acc += (LU[i * NG + l] * w[l]) * LU[j * NG + l];
                        Pgp[i * NG + j] = acc;
                    }
            }
        }
        clip_eig(Pgp, cfg[C_PW_MIN], cfg[C_PW_MAX]);
    }

    /* 6. the windowed score test of change-triggered forgetting (_change_test) */
    memset(Zn, 0, NG * sizeof(double));
    memset(Vn, 0, NG * NG * sizeof(double));
    if (forgetting == FORGET_CHANGE) {
        if (k < fast_end_in) {
            adapting = 1.0;                      /* suspended in a fast phase */
        } else {
            double PCt[NG * NY], Sg[NY * NY], CtS[NG * NY], J[9], ev[3], U[9];
            const double rho = cfg[C_RHO];
            /* a sensor newly excluded this sample: the window sums restart (they hold the
             * innovations of the filter that still used it; DualEKF._change_test) */
            const double *Zw = restart ? ZERO9 : Z0, *Vw = restart ? ZERO9 : V0;
            if (!gain_gamma(Pgp, Cg, Rg, PCt, Sg)) return S_GAMMA_NOT_PD;
            mtm(Cg, Sg, CtS, NG, NY, NY);
            mm(CtS, Cg, J, NG, NY, NG);
            for (i = 0; i < NG; i++) {
                double acc = 0.0;
                for (l = 0; l < NY; l++) acc += CtS[i * NY + l] * eps[l];
                Zn[i] = rho * Zw[i] + acc;                            /* score s_k */
            }
            for (i = 0; i < NG * NG; i++) Vn[i] = rho * rho * Vw[i] + J[i];  /* J_k */
            sym(Vn, NG);
            /* T = Z' V^+ Z (_score_statistic), or the one-sided T_loss (change_direction
             * "loss", sensor_fdi.loss_statistic; C_THRESHOLD is then its threshold) */
            if (icfg[I_LOSS]) {
                change_stat = loss_statistic(Zn, Vn);
            } else {
                eigh3(Vn, ev, U);
                if (ev[2] > 0.0) {
                    double acc = 0.0;
                    for (j = 0; j < NG; j++) {
                        double z = 0.0;
                        if (!(ev[j] > PINV_RTOL * ev[2])) continue;
                        for (l = 0; l < NG; l++) z += U[l * NG + j] * Zn[l];
                        acc += z * z / ev[j];
                    }
                    change_stat = acc;
                }
            }
            /* a sample the sensor tests explain (explained) takes no detection */
            if (k > fast_end_in && change_stat > cfg[C_THRESHOLD] && !explained) {
                const int hold = icfg[I_HOLD] > 1 ? icfg[I_HOLD] : 1;
                for (i = 0; i < NG; i++) Pgp[i * NG + i] += cfg[C_RESET_VAR];
                clip_eig(Pgp, cfg[C_PW_MIN], cfg[C_PW_MAX]);
                fast_end = k + hold;
                memset(Zn, 0, NG * sizeof(double));
                memset(Vn, 0, NG * NG * sizeof(double));
            }
            adapting = k < fast_end ? 1.0 : 0.0;
        }
    }

    /* 7. parameter filter measurement update (_update_parameters) */
    {
        double PCt[NG * NY], Sg[NY * NY], Kg[NG * NY], KC[9], I3[9], KR[NG * NY], M1[9];
        if (!gain_gamma(Pgp, Cg, Rg, PCt, Sg)) return S_GAMMA_NOT_PD;
        mm(PCt, Sg, Kg, NG, NY, NY);
        for (i = 0; i < NG; i++) {
            double acc = 0.0, v;
            for (l = 0; l < NY; l++) acc += Kg[i * NY + l] * eps[l];
            v = g0[i] + acc;
            gn[i] = v < cfg[C_GAMMA_MIN] ? cfg[C_GAMMA_MIN]
                    : (v > cfg[C_GAMMA_MAX] ? cfg[C_GAMMA_MAX] : v);
        }
        mm(Kg, Cg, KC, NG, NY, NG);
        for (i = 0; i < NG; i++)
            for (j = 0; j < NG; j++) I3[i * NG + j] = (i == j ? 1.0 : 0.0) - KC[i * NG + j];
        mm(I3, Pgp, M1, NG, NG, NG);
        mmt(M1, I3, Pgn, NG, NG, NG);
        mm(Kg, Rg, KR, NG, NY, NY);
        mmt(KR, Kg, M1, NG, NY, NG);
        for (i = 0; i < NG * NG; i++) Pgn[i] += M1[i];
        sym(Pgn, NG);
        clip_eig(Pgn, cfg[C_PW_MIN], cfg[C_PW_MAX]);
    }

    /* 8. posterior sensitivities (_posterior_sensitivity; eq. 4.6-4.7) */
    mm(IKC, dxp, dxn, n, n, NG);
    if (recurrent && !first) {
        double Se[NY], CtSe[NMAX], IKCdP[NMAX * NMAX];
        for (i = 0; i < NY; i++) {
            double acc = 0.0;
            for (l = 0; l < NY; l++) acc += Sinv[i * NY + l] * eps[l];
            Se[i] = acc;
        }
        for (i = 0; i < n; i++) CtSe[i] = i < NY ? Se[i] : 0.0;
        for (g = 0; g < NG; g++) {
            mm(IKC, dPp + g * NMAX * NMAX, IKCdP, n, n, n);
            for (i = 0; i < n; i++) {
                double acc = 0.0;
                for (l = 0; l < n; l++) acc += IKCdP[i * n + l] * CtSe[l];
                dxn[i * NG + g] += acc;                  /* dKx/dgamma_g eps, eq. 4.7 */
            }
            mmt(IKCdP, IKC, dPn + g * n * n, n, n, n);
            sym(dPn + g * n * n, n);
        }
    } else {
        memcpy(dPn, dP0, (size_t)NG * n * n * sizeof(double));
    }

    /* 9. the Mahalanobis norm of the innovation, sqrt(eps' S^-1 eps) */
    {
        double acc = 0.0;
        for (j = 0; j < NY; j++) {
            double row = 0.0;
            for (l = 0; l < NY; l++) row += eps[l] * Sinv[l * NY + j];
            acc += row * eps[j];
        }
        tail[3] = sqrt(acc > 0.0 ? acc : 0.0);
    }
    tail[0] = change_stat;
    tail[1] = fast_end;
    tail[2] = adapting;
    tail[4] = logdet;
    return OK;
}
/*
 * dual_ekf_step: one sample of DualEKF._compute.
 *
 * cfg  (C_SIZE)      vehicle (V_*), Q_c (n x n), R, Re (6 x 6), the scalar settings (C_*)
 * icfg (I_SIZE)      n, derivative, forgetting, weight_noise, method, substeps,
 *                    wrap_heading, change_hold samples, sensitivity exact,
 *                    change_direction loss (I_*)
 * in   (size + 12)   the state (layout(n)) of sample k - 1, then y (6), u(k-1) (3), k,
 *                    fast_end, first (1 for sample 0)
 * out  (size + 5)    the new state (layout(n)), then change_stat, fast_end, adapting (0/1),
 *                    innovation_norm, ln det S of the state filter's innovation
 *                    covariance (the drift hypothesis's likelihood)
 * Returns OK or a STATUS code (the dual EKF core, dual_ekf_core.c, holds the estimate and
 * reports a numerical failure for either).
 */
int dual_ekf_step(const double *cfg, const int *icfg, const double *in, double *out)
{
    double xp[NMAX], Pp[NMAX * NMAX], dxp[NMAX * NG], dPp[NDPHI * NMAX * NMAX], eps[NY];
    const int st = predict(cfg, icfg, in, xp, Pp, dxp, dPp, NULL, NULL, eps);
    if (st != OK) return st;
    return update(cfg, icfg, in, xp, Pp, dxp, dPp, eps, cfg + C_R, cfg + C_RE, 0, 0, out);
}

/*
 * The sample in two parts, for sensor FDI (docs/spec.md §12), whose tests and filter bank
 * sit between the time update and the measurement updates (DualEKF._sensor_step): the
 * standalone core (src/auvftc/standalone/c/dual_ekf_core.c) calls dual_ekf_predict, runs
 * its tests on the prediction, then dual_ekf_update with the prediction and innovation
 * they leave (a bank filter's on a hand-over) and R, Re scaled for the excluded channels.
 * dual_ekf_step is the two with the settings' R, Re and neither flag.
 *
 * dual_ekf_predict: in as dual_ekf_step's; pred (PR_SIZE = 528) receives x- (PR_XP),
 * P- (PR_PP), dx-/dgamma (PR_DXP), dP-/dgamma_i (PR_DPP, slots of NMAX^2), phi (PR_PHI),
 * Q_d (PR_QD), eps (PR_EPS); phi and Q_d are not written at sample 0. Returns OK or a
 * STATUS code.
 * dual_ekf_predict_state: the time update of another state (x, P) of dimension n with
 * the prediction's phi and Q_d and the sample's u(k-1) and gamma- (the bank filters'
 * `predict`, sensor_bank.SensorBank.step): xp = F(x, u, gamma), Pp = sym(phi P phi' +
 * Q_d) / lambda_x.
 * dual_ekf_update: in as dual_ekf_predict's, pred with x-, P-, eps possibly replaced,
 * R and Re (6 x 6), explained, restart (update()); out as dual_ekf_step's.
 */
int dual_ekf_predict(const double *cfg, const int *icfg, const double *in, double *pred)
{
    return predict(cfg, icfg, in, pred + PR_XP, pred + PR_PP, pred + PR_DXP, pred + PR_DPP,
                   pred + PR_PHI, pred + PR_QD, pred + PR_EPS);
}

void dual_ekf_predict_state(const double *cfg, const int *icfg, const double *pred,
                            const double *x, const double *P, const double *u,
                            const double *gamma, double *xp, double *Pp)
{
    const int n = icfg[I_N];
    double dc[3] = {0.0, 0.0, 0.0}, xF[6];
    int i;
    if (HAS_DRIFT(n)) {
        dc[0] = x[6];
        dc[1] = x[7];
    }
    auv_model_F(cfg + C_VEH, x, u, gamma, dc, cfg[C_TS], icfg[I_SUBSTEPS], icfg[I_EULER], xF);
    for (i = 0; i < 6; i++) xp[i] = xF[i];
    for (i = 6; i < n; i++) xp[i] = x[i];
    propagate_covariance(pred + PR_PHI, pred + PR_QD, P, n, 1.0 / cfg[C_LAMBDA_X], Pp);
}

int dual_ekf_update(const double *cfg, const int *icfg, const double *in, const double *pred,
                    const double *R, const double *Re, int explained, int restart,
                    double *out)
{
    return update(cfg, icfg, in, pred + PR_XP, pred + PR_PP, pred + PR_DXP, pred + PR_DPP,
                  pred + PR_EPS, R, Re, explained, restart, out);
}
