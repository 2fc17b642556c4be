/* Small numerical helpers of the dual EKF's compiled sample (dual_ekf_step.c) that the
 * standalone FMU's sensor FDI (standalone/c/sensor_fdi_core.c) uses too: one definition,
 * included by both (static: each translation unit gets its own copy). */
#ifndef DEKF_COMMON_H
#define DEKF_COMMON_H

#include <math.h>
#include <string.h>

#define DEKF_PI 3.14159265358979323846
/* cyclic Jacobi on 3 x 3: a rotation is skipped once |a_pq| is below this fraction of
 * sqrt(|a_pp a_qq|) (relative accuracy), and at most this many sweeps are made
 * (quadratic convergence takes 4-6) */
#define JACOBI_RTOL 1e-18
#define JACOBI_SWEEPS 50
/* above this |theta| the rotation's t = 1 / (2 theta) (theta^2 would overflow) */
#define JACOBI_THETA_BIG 1e150

/* A = (A + A') / 2 in place (base.symmetrize) */
static void sym(double *A, int n)
{
    int i, j;
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            const double v = 0.5 * (A[i * n + j] + A[j * n + i]);
            A[i * n + j] = A[j * n + i] = v;
        }
}

/* eigenvalues ev (ascending) and eigenvectors V (columns) of the symmetric 3 x 3 A
 * (numpy.linalg.eigh), by cyclic Jacobi rotations */
static void eigh3(const double *A0, double *ev, double *V)
{
    static const int P[3] = {0, 0, 1}, Q[3] = {1, 2, 2};
    double A[9];
    int sweep, r, i, j;
    memcpy(A, A0, sizeof(A));
    memset(V, 0, 9 * sizeof(double));
    V[0] = V[4] = V[8] = 1.0;
    for (sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (r = 0; r < 3; r++) {
            const int p = P[r], q = Q[r], o = 3 - p - q;
            const double apq = A[3 * p + q], app = A[3 * p + p], aqq = A[3 * q + q];
            double theta, t, c, s, arp, arq;
            if (apq == 0.0 || fabs(apq) <= JACOBI_RTOL * sqrt(fabs(app * aqq))) continue;
            rotated = 1;
            theta = (aqq - app) / (2.0 * apq);
            if (fabs(theta) > JACOBI_THETA_BIG)
                t = 0.5 / theta;
            else
                t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
            c = 1.0 / sqrt(t * t + 1.0);
            s = t * c;
            A[3 * p + p] = app - t * apq;
            A[3 * q + q] = aqq + t * apq;
            A[3 * p + q] = A[3 * q + p] = 0.0;
            arp = A[3 * o + p];
            arq = A[3 * o + q];
            A[3 * o + p] = A[3 * p + o] = c * arp - s * arq;
            A[3 * o + q] = A[3 * q + o] = s * arp + c * arq;
            for (i = 0; i < 3; i++) {
                const double vp = V[3 * i + p], vq = V[3 * i + q];
                V[3 * i + p] = c * vp - s * vq;
                V[3 * i + q] = s * vp + c * vq;
            }
        }
        if (!rotated) break;
    }
    for (i = 0; i < 3; i++) ev[i] = A[3 * i + i];
    /* ascending order, columns of V with them (insertion sort of three) */
    for (i = 1; i < 3; i++)
        for (j = i; j > 0 && ev[j - 1] > ev[j]; j--) {
            double tmp = ev[j];
            ev[j] = ev[j - 1];
            ev[j - 1] = tmp;
            for (r = 0; r < 3; r++) {
                tmp = V[3 * r + j];
                V[3 * r + j] = V[3 * r + j - 1];
                V[3 * r + j - 1] = tmp;
            }
        }
}

/* dynamics.wrap_angle: a wrapped to (-pi, pi], numpy's floating modulo */
static double wrap_angle(double a)
{
    const double two_pi = 2.0 * DEKF_PI;
    double m = fmod(a + DEKF_PI, two_pi);
    if (m != 0.0) {
        if ((two_pi < 0.0) != (m < 0.0)) m += two_pi;
    } else {
        m = copysign(0.0, two_pi);
    }
    m -= DEKF_PI;
    return m == -DEKF_PI ? DEKF_PI : m;
}

/* the largest order chol_inv takes (the dual EKF's state with its drift states) */
#define DEKF_CHOL_NMAX 8

/* S^-1 = L^-T L^-1 (n x n) from the Cholesky factor L of the symmetric S, as base.gain
 * takes it, and ln det S = 2 sum ln L_jj into *logdet unless it is NULL; returns 0 if S
 * is not positive definite (a pivot <= 0). A NaN pivot goes through, as numpy's
 * cholesky lets it: the NaN reaches the outputs, which the caller rejects as non-finite
 * (the same report as the reference path's). */
static int chol_inv(const double *S, double *Sinv, int n, double *logdet)
{
    double L[DEKF_CHOL_NMAX * DEKF_CHOL_NMAX], Li[DEKF_CHOL_NMAX * DEKF_CHOL_NMAX];
    int i, j, l;
    memset(L, 0, sizeof(L));
    memset(Li, 0, sizeof(Li));
    for (j = 0; j < n; j++) {
        double d = S[j * n + j];
        for (l = 0; l < j; l++) d -= L[j * n + l] * L[j * n + l];
        if (d <= 0.0) return 0;
        L[j * n + j] = sqrt(d);
        for (i = j + 1; i < n; i++) {
            double a = S[i * n + j];
            for (l = 0; l < j; l++) a -= L[i * n + l] * L[j * n + l];
            L[i * n + j] = a / L[j * n + j];
        }
    }
    if (logdet) {
        double acc = 0.0;
        for (j = 0; j < n; j++) acc += log(L[j * n + j]);
        *logdet = 2.0 * acc;
    }
    for (i = 0; i < n; i++) {
        Li[i * n + i] = 1.0 / L[i * n + i];
        for (j = 0; j < i; j++) {
            double a = 0.0;
            for (l = j; l < i; l++) a += L[i * n + l] * Li[l * n + j];
            Li[i * n + j] = -a / L[i * n + i];
        }
    }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double a = 0.0;
            for (l = (i > j ? i : j); l < n; l++) a += Li[l * n + i] * Li[l * n + j];
            Sinv[i * n + j] = a;
        }
    return 1;
}

#endif
