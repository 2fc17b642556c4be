/* Sensor fault detection, isolation and exclusion of the standalone DualEKF unit
 * (docs/spec.md §12, docs/sensor_faults.md): auvftc.observers.sensor_fdi.SensorFDI (the
 * four tests per channel, the actuator hypothesis beside the dual EKF, exclusion, the bias
 * estimate, recovery), auvftc.observers.sensor_bank.SensorBank (the six one-channel-out
 * filters, isolation "bank") and DualEKF._sensor_step (what the dual EKF does with them
 * between its time update and its measurement updates) in C, called from
 * dual_ekf_core.c.
 *
 * The thresholds are chi-square quantiles, which Python takes from scipy.stats.chi2.isf:
 * here sfdi_chi2_isf (sensor_fdi_core.c: the closed-form survival function of an integer
 * number of degrees of freedom, solved by Newton from the Wilson-Hilferty value; equal to
 * scipy's to 1e-12 relative, tests/test_standalone_dual_ekf.py), computed once at init.
 *
 * Windows: the tests' window (window_s / Ts samples) and the bank's (bank_window_s / Ts)
 * are fixed-size arrays of SFDI_WINDOW_MAX samples in the state (the state stays a plain
 * struct, copied by fmi2GetFMUstate); a longer window is refused at init, naming the key.
 *
 * Strict C11, libc and libm only; no globals but constant tables; no I/O.
 */
#ifndef SENSOR_FDI_CORE_H
#define SENSOR_FDI_CORE_H

#include <stdint.h>

#include "auvftc_core.h"

#define SFDI_NCH 6              /* measured channels y = [x, y, psi, u, v, r] */
#define SFDI_WINDOW_MAX 256     /* longest window [samples] of the tests and of the bank */
#define SFDI_NMAX 9             /* the dual EKF's largest state (drift-aware, with the
                                   aiding fusion's gyro-heading bias) */

/* the settings (SensorFDISettings, validated by dual_ekf_core.c) and the constants
 * SensorFDI.__init__ derives from them */
typedef struct {
    double Ts, start_s, exclusion_scale, beta;
    int exclude;                /* response = "exclude" (else "detect") */
    int bank;                   /* isolation = "bank" (else "own") */
    int L, n_stuck, n_recover, L_bank, n_confirm, n_confirm_ambiguous;
    double h_gate, h_mean, h_bias, h_bank, h1, h3;
    double h_var[SFDI_WINDOW_MAX];  /* the variance test's threshold with 1..L samples */
} sfdi_consts;

/* SensorFDI's packed state (its _views), the counts as the doubles Python keeps */
typedef struct {
    double zbuf[SFDI_WINDOW_MAX][SFDI_NCH];   /* normalised innovations, a ring */
    double abuf[SFDI_WINDOW_MAX][12];         /* the actuator hypothesis' C' D^-1 eps (3),
                                                 C' D^-1 C (9) per sample, a ring */
    double y_prev[SFDI_NCH], stuck[SFDI_NCH], flag[SFDI_NCH], quiet[SFDI_NCH];
    double bias[SFDI_NCH], confirm[SFDI_NCH], excluded[SFDI_NCH];
    double last_gate[SFDI_NCH], prev_gate[SFDI_NCH];
    double pos, seen, t_det;
} sfdi_state;

/* SensorBank's packed state: the six filters (n states each) */
typedef struct {
    double x[SFDI_NCH][SFDI_NMAX], P[SFDI_NCH][SFDI_NMAX * SFDI_NMAX];
    double z[SFDI_NCH][SFDI_WINDOW_MAX][SFDI_NCH];
    double Z[SFDI_NCH][3], V[SFDI_NCH][9];
    double pos, seen;
} sfdi_bank;

/* what one sample of the dual EKF hands the sensor step (DualEKF._sensor_step's
 * arguments and the filter's attributes it reads) */
typedef struct {
    int n;                      /* state dimension, 6 or 8 */
    int first;                  /* sample 0: the bank updates its prior only */
    int change;                 /* forgetting = change_triggered */
    double k, fast_end;         /* the sample index and the filter's fast_end */
    double change_stat;         /* the filter's change statistic of the previous sample */
    double change_threshold, change_rho;
    int wrap;                   /* wrap_heading */
    const double *y;            /* the measurement (6) */
    const double *R;            /* the settings' R (6 x 6) */
    const double *P_gamma;      /* P_gamma of the previous sample (3 x 3) */
    const double *C_dx;         /* C dx-/dgamma (6 x 3; the first six rows of dx-/dgamma) */
    /* the bank filters' time update with the main filter's phi and Q_d (sensor_bank's
     * `predict`; not called at sample 0): (x, P) -> (x-, P-) */
    void (*predict)(void *ctx, const double *x, const double *P, double *xp, double *Pp);
    void *ctx;
    /* applied to each bank filter's (x (n), P (n x n)) in place after its update
     * (SensorBank.step's post_update: the aiding sensors' fusion, observers.aiding, so
     * that a filter without a position channel still has the fix); NULL: none */
    void (*post_update)(void *ctx, double *x, double *P);
    void *post_ctx;
} sfdi_sample;

/* the sample's outcome for the dual EKF's measurement updates */
typedef struct {
    double R_scale[SFDI_NCH];   /* the factor on each channel's noise variance */
    int explained;              /* no change detection this sample (DualEKF._change_test) */
    int restart;                /* a channel was newly excluded: the change test restarts */
} sfdi_result;

/* chi2_dof^-1(1 - alpha) (scipy.stats.chi2.isf(alpha, dof)) for 0 < alpha < 1 and an
 * integer dof >= 1; NaN outside */
double sfdi_chi2_isf(double alpha, int dof);

/* dynamics.wrap_angle: a wrapped to (-pi, pi] (the kernel's, numpy's floating modulo;
 * for the dual EKF core's aiding fusion) */
double sfdi_wrap_angle(double a);

/* SensorFDI.__init__ (and bank_for's window): the constants of the settings with sample
 * time Ts. Nonzero (err names the key) when a window exceeds SFDI_WINDOW_MAX samples. */
int sfdi_init(sfdi_consts *c, double Ts, double alpha, double gate_alpha, double window_s,
              double stuck_s, double start_s, double recovery_s, double bias_window_s,
              int exclude, double exclusion_scale, int bank, double bank_window_s,
              double confirm_s, double confirm_ambiguous_s, auvftc_err *err);

/* SensorFDI.initial and SensorBank.initial(x0 (n), P0 (n x n)) */
void sfdi_reset(const sfdi_consts *c, sfdi_state *s, sfdi_bank *b, int n, const double *x0,
                const double *P0);

/* DualEKF._sensor_step: from the states s0, b0 of the previous sample, the new ones
 * s, b (which may not alias s0, b0); x_pred (n), P_pred (n x n) and eps (6) are the
 * prediction and innovation, replaced in place by what the measurement updates take
 * (eps with the excluded channels 0; a bank filter's prediction on a hand-over). */
void sfdi_step(const sfdi_consts *c, const sfdi_state *s0, const sfdi_bank *b0,
               const sfdi_sample *in, double *x_pred, double *P_pred, double *eps,
               sfdi_state *s, sfdi_bank *b, sfdi_result *res);

/* SensorFDI.outputs: sensor_fault (6), sensor_bias_hat (6), sensor_detection_time */
void sfdi_outputs(const sfdi_state *s, int *fault, double *bias, double *detection_time);

/* the first of the states' values that is not finite ("bank_state", "sensor_state": the
 * keys DualEKF._check_finite names, in its order), or NULL */
const char *sfdi_nonfinite(const sfdi_consts *c, const sfdi_state *s, const sfdi_bank *b,
                           int n);

#endif /* SENSOR_FDI_CORE_H */
