/* The DualEKF unit's core (auvftc_core.h): one sample of
 * auvftc.observers.dual_ekf.DualEKF.step(y, u, aid) in C, for the standalone DualEKF FMU.
 *
 * What it computes (docs/spec.md §3.1, §3.4-3.6, §12, thesis Algorithm 2; docs/observers.md,
 * docs/sensor_faults.md):
 *   - the filter sample itself: dual_ekf_step (src/auvftc/observers/kernel/dual_ekf_step.c,
 *     the compiled sample, linked as its own translation unit):
 *     time updates, the shared innovation, both measurement updates, forgetting
 *     (uniform, directional, change_triggered with its score test), the sensitivities
 *     (sensitivity "zoh", or "exact" with the exact Jacobians of the RK4 / Euler step);
 *   - with sensor_fdi.enabled, the same sample in its two parts (dual_ekf_predict,
 *     dual_ekf_update) with the sensor tests, the one-channel-out filter bank, exclusion
 *     and the bias estimates between them (sensor_fdi_core.c: SensorFDI, SensorBank,
 *     DualEKF._sensor_step);
 *   - with aiding.enabled, the aiding sensors (observers/aiding.py AidingFilter,
 *     docs/sensor_faults.md §4): the gyro heading's bias as the filters' last state, the
 *     gyro heading and the delayed acoustic fix (retrodicted, gated by chi2(2)) fused
 *     into the state filter after its update and into every bank filter after its
 *     update, the fix's outlier / timeout flag, the gyro heading's rate test, and the
 *     aiding's rules of the change test (a restart after a gyro flag; a compass-gyro
 *     disagreement explains the innovations); each filter (and the drift-free twin) its
 *     own aiding state;
 *   - around it what DualEKF / Observer do in Python: the input checks and
 *     reject-and-hold (Observer.step), the finiteness check of the new values
 *     (Observer._check_finite), the fault detector (fdi.FaultDetector), and the drift
 *     hypothesis of drift_select (DualEKF._compute: the twin filter without drift
 *     states, the windowed log-likelihood ratio, the detections the drift-aware filter
 *     shares with it), and the outputs (DualEKF._output_fields).
 *
 * Every setting of DualEKFSettings has a standalone form. Where it differs from the
 * Python filter (all outside the shipped runs):
 *   - a sample whose block matrix exponential has 1-norm above 64 (dual_ekf_step declines;
 *     the numpy reference takes scipy's expm there) is a numerical failure here (status 1,
 *     estimate held): never at Ts = 0.2 s with the bundled models;
 *   - a duration whose sample count (change_hold_s, fdi.hold_time, drift_select_min_s
 *     over Ts) reaches 2^53 is refused at init, and so is a sensor FDI window
 *     (sensor_fdi.window_s, bank_window_s over Ts) of more than SFDI_WINDOW_MAX = 256
 *     samples, and, with aiding.enabled, a rate-test window (aiding.heading2_window_s
 *     over Ts) of more than DEKF_AID_WINDOW_MAX = 512 samples (fixed arrays in the state);
 *   - the chi-square thresholds of sensor FDI and of the aiding fusion are
 *     sfdi_chi2_isf's, equal to scipy's to about 1e-14 relative (a decision on exactly
 *     the threshold could differ);
 *   - step_time is 0 (no clock in the core).
 * Accuracy: this core is the Python DualEKF's fast path too (dual_ekf_core_lib.c through
 * observers/kernel/core.py), so the Python and the standalone FMU compute the same bits
 * with the same compiler flags (strict ISO C, no floating-point contraction: gcc -std=c11,
 * or clang / zig cc with -ffp-contract=off); against the numpy reference about 1e-11
 * relative over 450 samples, the sensor flags and detection times exactly
 * (tests/test_standalone_dual_ekf.py). Stack use of a sample:
 * about 45 kB (gcc -fstack-usage; the sensor FDI and aiding states of the next sample are
 * kept in the core).
 *
 * The configuration is a plain struct with one field per settings key
 * (DualEKFSettings; the nested tables fdi, sensor_fdi and aiding as sub-structs). The FMI layer
 * fills it generically through dual_ekf_fields (key, type, count, offset, choices),
 * starting from dual_ekf_config_defaults or dual_ekf_config_preset, then validates it
 * with dual_ekf_core_init. Choices are stored as the index of the string in the field's
 * choice list, booleans as 0 / 1.
 */
#ifndef DUAL_EKF_CORE_H
#define DUAL_EKF_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "auvftc_core.h"
#include "sensor_fdi_core.h"

/* ---- configuration (DualEKFSettings, FDISettings, SensorFDISettings) ------------------- */

/* choice indices (the strings of dual_ekf_fields[i].choices, in this order) */
enum { DEKF_METHOD_RK4 = 0, DEKF_METHOD_EULER = 1 };
enum { DEKF_WEIGHT_RE = 0, DEKF_WEIGHT_FULL = 1 };
enum { DEKF_FORGET_UNIFORM = 0, DEKF_FORGET_DIRECTIONAL = 1, DEKF_FORGET_CHANGE = 2 };
enum { DEKF_DIRECTION_TWO_SIDED = 0, DEKF_DIRECTION_LOSS = 1 };
enum { DEKF_DERIV_RECURRENT = 0, DEKF_DERIV_STATIC = 1 };
enum { DEKF_SENS_ZOH = 0, DEKF_SENS_EXACT = 1 };
enum { DEKF_KERNEL_FAST = 0, DEKF_KERNEL_REFERENCE = 1 };
enum { DEKF_RESPONSE_EXCLUDE = 0, DEKF_RESPONSE_DETECT = 1 };
enum { DEKF_ISOLATION_BANK = 0, DEKF_ISOLATION_OWN = 1 };

/* fdi.* (observers/fdi.py FDISettings) */
typedef struct {
    double threshold;     /* smallest loss 1 - gamma_hat that is a fault, (0, 1] */
    double k_sigma;       /* the loss must exceed k_sigma sqrt(P_gamma_ii), >= 0 */
    double hold_time;     /* [s] the condition must hold, >= 0 */
    int latch;            /* bool: keep a flag raised once detected */
    int enabled;          /* bool: run the test at all */
} dual_ekf_fdi_config;

/* sensor_fdi.* (observers/sensor_fdi.py SensorFDISettings, docs/spec.md §12): validated
 * as Python does (and a window of more than SFDI_WINDOW_MAX samples refused) */
typedef struct {
    int enabled;
    double alpha, gate_alpha, window_s, stuck_s, start_s, recovery_s, bias_window_s;
    int response;         /* choice: exclude, detect */
    double exclusion_scale;
    int isolation;        /* choice: bank, own */
    double bank_window_s, confirm_s, confirm_ambiguous_s;
} dual_ekf_sensor_fdi_config;

/* aiding.* (observers/aiding.py AidingSettings, docs/sensor_faults.md §4): the fusion of
 * the acoustic position fix and the gyro heading (off by default: the filter is then
 * unchanged); validated as Python does (and a rate-test window of more than
 * DEKF_AID_WINDOW_MAX samples refused while it is on) */
typedef struct {
    int enabled;
    double fix_std;               /* [m] the fix noise the filter assumes (> 0 when on) */
    double fix_gate_alpha;        /* outlier gate's false rejections per fix (chi2(2)) */
    double fix_max_age_s;         /* [s] the oldest fix used */
    double fix_timeout_s;         /* [s] no fix for this long: the fix is flagged lost */
    double outlier_hold_s;        /* [s] a rejected fix keeps the fix flagged this long */
    double heading2_std;          /* [rad] the gyro heading's white noise */
    double heading2_rw;           /* [rad/sqrt(s)] its bias random walk */
    double heading2_bias_sd0;     /* [rad] the prior sd of the bias (prior mean 0) */
    double heading2_alpha;        /* false alarms per sample of the rate test (chi2(1)) */
    double heading2_window_s;     /* [s] the rate test's longest window */
    double heading2_confirm_s;    /* [s] how long the rate test fires before the flag */
    double disagreement_alpha;    /* level of the compass-gyro disagreement (chi2(1)) */
} dual_ekf_aiding_config;

/* DualEKFSettings (observers/settings.py), one field per key; matrices row-major */
typedef struct {
    double Ts;                    /* [s] sample time */
    double x0[6];                 /* prior of the state at t_0 */
    double P0[36];                /* its covariance (6 x 6) */
    double R[36];                 /* measurement noise covariance (6 x 6) */
    double Q[36];                 /* process noise intensity (6 x 6, continuous) */
    double lambda_x;              /* state covariance forgetting, (0, 1] */
    int substeps;                 /* steps of the discrete model F per sample, [1, 1000] */
    int method;                   /* choice: rk4, euler */
    int wrap_heading;             /* bool */
    double gamma0[3];             /* prior of gamma */
    double Pw0[9];                /* its covariance P_gamma (3 x 3) */
    double Re[36];                /* weight filter's innovation noise (6 x 6) */
    int weight_noise;             /* choice: Re, full */
    double lambda_w;              /* weight forgetting factor, (0, 1] */
    int forgetting;               /* choice: uniform, directional, change_triggered */
    double excitation_ref;
    double lambda_slow, lambda_fast, change_rho, change_threshold;
    int change_direction;         /* choice: two_sided, loss (the change test's statistic) */
    double change_loss_threshold; /* the threshold of the one-sided statistic ("loss") */
    double change_hold_s, change_reset_sd;
    double pw_max, pw_min, gamma_min, gamma_max;
    int derivative;               /* choice: recurrent, static */
    int sensitivity;              /* choice: zoh, exact */
    int drift_aware;              /* bool */
    double drift_q;
    double drift0[2];
    double drift_P0;
    int drift_select;             /* bool */
    double drift_select_rho, drift_select_threshold, drift_select_min_s;
    dual_ekf_fdi_config fdi;
    dual_ekf_sensor_fdi_config sensor_fdi;
    int kernel;                   /* choice: fast, reference (both run the compiled
                                     sample here: they agree to 1e-9, docs/observers.md) */
    dual_ekf_aiding_config aiding;
} dual_ekf_config;

/* the field table: what the FMI layer needs to set a field from an FMU parameter or
 * from the TOML `settings` text without knowing the struct */
typedef enum { DEKF_REAL = 0, DEKF_INT = 1, DEKF_BOOL = 2, DEKF_CHOICE = 3 } dual_ekf_type;

typedef struct {
    const char *key;              /* settings key as in Python / TOML ("fdi.threshold") */
    dual_ekf_type type;           /* DEKF_REAL: double[count]; the others: int[count] */
    int count;                    /* 1, 2, 3, 6, or rows * rows for a matrix */
    int rows;                     /* a matrix's order (count = rows * rows), else 0 */
    size_t offset;                /* offsetof(dual_ekf_config, ...) */
    const char *const *choices;   /* DEKF_CHOICE: the allowed strings (NULL-terminated) */
    int fmu_parameter;            /* 1: an FMU parameter of its own (a matrix: its
                                     diagonal 'R[i]'); 0: only in the `settings` text */
} dual_ekf_field;

extern const dual_ekf_field dual_ekf_fields[];
extern const size_t dual_ekf_n_fields;

/* the field of a key (NULL if unknown) */
const dual_ekf_field *dual_ekf_field_find(const char *key);

/* DualEKFSettings() (the default preset) */
void dual_ekf_config_defaults(dual_ekf_config *cfg);

/* the defaults with a named preset applied (DualEKFSettings._presets: default, thesis,
 * drift_aware, static); an unknown name: message naming 'preset', cfg unchanged */
int dual_ekf_config_preset(dual_ekf_config *cfg, const char *name, auvftc_err *err);

/* Generic setters through the table (no validation of the value beyond its shape: that
 * is dual_ekf_core_init's). set_real: a real field; a matrix takes count 1 (times I),
 * rows (the diagonal, off-diagonal entries zeroed) or rows * rows (row-major), as
 * config.as_symmetric_matrix; a vector takes its count. set_diag: entry i (0-based) of a
 * real vector, or the diagonal entry (i, i) of a matrix (what the FMU parameter 'R[i+1]'
 * sets). set_int: an int or bool field (a bool takes 0 / 1 only). set_choice: a choice
 * field by its string. Unknown key or wrong shape: message, nonzero, cfg unchanged. */
int dual_ekf_config_set_real(dual_ekf_config *cfg, const char *key, const double *v,
                             int count, auvftc_err *err);
int dual_ekf_config_set_diag(dual_ekf_config *cfg, const char *key, int i, double v,
                             auvftc_err *err);
int dual_ekf_config_set_int(dual_ekf_config *cfg, const char *key, int v, auvftc_err *err);
int dual_ekf_config_set_choice(dual_ekf_config *cfg, const char *key, const char *v,
                               auvftc_err *err);

/* ---- state ------------------------------------------------------------------------------ */

/* the largest state: the six, the drift states (drift_aware) and the gyro heading's bias
 * (aiding.enabled: the last state) */
#define DEKF_NMAX 9
/* dual_ekf_step's layout of the filter state for n = 9 (observers/kernel Layout) plus its
 * input / output tails; and its configuration sizes (C_SIZE, I_SIZE of dual_ekf_step.c:
 * the vehicle (24), Q_c (9 x 9), R, Re (6 x 6), 13 scalars; 10 integers) */
#define DEKF_STATE_MAX (9 + 81 + 3 + 9 + 27 + 243 + 3 + 9)
#define DEKF_KCFG_SIZE (24 + 81 + 36 + 36 + 13)
#define DEKF_KICFG_SIZE 10

/* the aiding fusion's rate-test window (heading2_window_s / Ts samples): fixed arrays of
 * this many samples in the state; a longer window is refused at init, naming the key */
#define DEKF_AID_WINDOW_MAX 512

/* what the aiding sensors deliver at one sample (model.aiding.AidingSample) */
typedef struct {
    double fix_x, fix_y;          /* [m] the last delivered fix (held) */
    double fix_t;                 /* [s] its time of validity, on the library's axis
                                     t_k = k Ts (the FMU subtracts startTime) */
    int fix_valid;                /* a new fix is delivered at this sample */
    double heading2;              /* [rad] the gyro heading at t_k */
} dual_ekf_aid;

/* the constants AidingFilter.__init__ derives from the settings */
typedef struct {
    int L;                        /* the rate test's longest window [samples] */
    double gate;                  /* chi2_2^-1(1 - fix_gate_alpha) */
    double rate_threshold;        /* chi2_1^-1(1 - heading2_alpha) */
    double explain_threshold;     /* chi2_1^-1(1 - disagreement_alpha) */
    double q_b;                   /* heading2_rw^2 Ts: the bias's variance per sample */
    double R_psi;                 /* the compass's noise variance R[2][2] */
    double rate_var[DEKF_AID_WINDOW_MAX];   /* Var D_m of the rate test, m = 1..L */
} dual_ekf_aiding_consts;

/* observers.aiding.AidingState (its fields and their meaning; the counts as int64) */
typedef struct {
    double b_hat, P_b;            /* [rad], [rad^2] the gyro-heading bias estimate */
    double last_fix_t;            /* [s] the last fix fused (-inf: none yet) */
    double outlier_until;         /* [s] the fix flagged as an outlier until then */
    double h2_window[DEKF_AID_WINDOW_MAX + 1];   /* gyro headings [rad], a ring */
    double r_window[DEKF_AID_WINDOW_MAX + 1];    /* measured yaw rates [rad/s], a ring */
    int64_t pos, seen;            /* the rings' position and samples in them */
    double rate_alarm_t;          /* [s] since when the rate test fires (NaN: it does not) */
    double d_window[DEKF_AID_WINDOW_MAX];        /* normalised disagreements, a ring */
    int64_t d_pos, d_seen;
    int flags[2];                 /* fix, heading2 (AIDING_FLAGS) */
    int64_t fix_rejected;         /* rejected fixes so far */
    double flag_time[2];          /* [s] the first flag of each (-1: never) */
} dual_ekf_aiding_state;

/* the outputs of one sample (ObserverOutput as the DualEKF FMU publishes it) */
typedef struct {
    double x_hat[6], gamma_hat[3], P_diag[6];
    double innovation_norm;       /* -1 when the sample was rejected */
    double step_time;             /* always 0 here: the core has no clock (the FMI layer
                                     may measure the wall time and overwrite it) */
    int status;                   /* 0 ok, 1 rejected / numerical failure (held) */
    double d_hat[2];              /* NED drift force [N] (0 unless drift_aware) */
    double Pw_diag[3];
    double detection_time[3];     /* [s] on the library's axis t_k = k Ts (-1: none); the
                                     FMU adds startTime to the nonnegative ones */
    int fault_detected[3];
    int adapting;
    double change_stat;
    int drift_selected;
    int sensor_fault[6];          /* sensor FDI (0, 0 and -1 when it is off) */
    double sensor_bias_hat[6];
    double sensor_detection_time;
    int aiding_fault[2];          /* the aiding fusion: fix, gyro heading flagged (0, 0,
                                     -1, -1 and 0 when it is off) */
    double aiding_detection_time[2];  /* [s] their first flags (-1: none; library axis) */
    double heading2_bias_hat;     /* [rad] the gyro heading's bias estimate */
    double t;                     /* t_k = k Ts of this sample [s] */
    int64_t k;                    /* sample index (-1 before the first sample) */
    char message[AUVFTC_ERR_LEN]; /* with status 1: what happened (Python's status text) */
} dual_ekf_outputs;

/* one filter (the main one, or the drift-free twin of drift_select, docs/observers.md
 * "Drift hypothesis") */
typedef struct {
    int n;                             /* 6, or 8 with the drift states, plus 1 with the
                                          gyro heading's bias (the last state) */
    int drift, bias;                   /* the drift states at 6, 7; the bias at n - 1 */
    double kcfg[DEKF_KCFG_SIZE];       /* dual_ekf_step's cfg (constant after init) */
    int kicfg[DEKF_KICFG_SIZE];        /* its icfg (constant after init) */
    double s[DEKF_STATE_MAX];          /* x, P, gamma, P_gamma, dx/dgamma, dP/dgamma,
                                          change_Z, change_V (layout(n)) */
    double change_stat;
    int64_t fast_end;                  /* first sample after the current fast phase */
    int adapting;
    double innovation_norm;
    /* fdi.FaultDetector */
    int64_t fdi_count[3], fdi_clear[3];
    int detected[3];
    double detection_time[3];
    /* the aiding fusion's state (observers.aiding; each filter has its own, as the
     * drift-free twin of the Python filter has its own AidingFilter) */
    dual_ekf_aiding_state aiding;
} dual_ekf_filter;

typedef struct {
    uint32_t magic;                    /* set by dual_ekf_core_init */
    dual_ekf_config cfg;               /* validated (matrices symmetrised) */
    int64_t hold;                      /* change_hold_s in samples */
    int64_t fdi_hold;                  /* fdi.hold_time in samples (>= 1) */
    int64_t drift_min_samples;         /* drift_select_min_s in samples (>= 1) */
    int has_alt;                       /* drift_select: the drift-free twin runs */
    int64_t k;                         /* the next sample's index */
    dual_ekf_filter main, alt;
    double drift_llr;                  /* the drift hypothesis (DualEKF._compute) */
    int64_t drift_evidence;
    int drift_selected;
    dual_ekf_outputs out;              /* the latest sample's outputs */
    /* sensor FDI (sensor_fdi.enabled; sensor_fdi_core.h): its constants, the tests' and
     * the bank's state, and the next sample's (written by a sample, committed unless it
     * is rejected: the stack would otherwise hold them) */
    sfdi_consts sfdi;
    sfdi_state sensor, sensor_next;
    sfdi_bank bank, bank_next;
    /* the aiding fusion (aiding.enabled; observers.aiding): its constants and the next
     * sample's state of each filter (main, twin; committed unless the sample is
     * rejected) */
    dual_ekf_aiding_consts aid;
    dual_ekf_aiding_state aiding_next[2];
} dual_ekf_core;

/* Validate cfg as DualEKFSettings does (messages name the FMU variable: 'lambda_w',
 * 'R[1]'..'R[6]', 'x0[3]', or 'fdi.threshold' (in parameter 'settings')), refuse a
 * sensor FDI window beyond SFDI_WINDOW_MAX samples and an aiding rate-test window beyond
 * DEKF_AID_WINDOW_MAX, and reset the core to the prior (the outputs those of
 * Observer.reset). The core cannot know where a value came from: the FMI layer turns a
 * name into "'key' (in parameter 'settings')" when the `settings` text gave that value,
 * and may narrow 'R[1]'..'R[6]' to the entries the host set (SettingsBinder.fmu_message).
 * veh: the vehicle of the `model` parameter. On error core is untouched. */
int dual_ekf_core_init(dual_ekf_core *core, const dual_ekf_config *cfg,
                       const auvftc_vehicle *veh, auvftc_err *err);

/* Observer.reset: back to the prior at t_0 (the next sample is k = 0) */
void dual_ekf_core_reset(dual_ekf_core *core);

/* One sample: y (6) the measurement at t_k, u (3) the input applied over the previous
 * sample (u(k-1)); the outputs are in core->out. A non-finite input or a numerical
 * failure is not an error of the call: as in Python the estimate is held, the sample
 * counter advances, out.status = 1 and out.message says what happened; the return is 0.
 * Returns nonzero (err set, core unchanged) only for a core that was not initialised. */
int dual_ekf_core_step(dual_ekf_core *core, const double y[6], const double u[3],
                       auvftc_err *err);

/* The same sample with the aiding sensors' sample aid (DualEKF.step(y, u, aid)): with
 * aiding.enabled the fix and the gyro heading are fused into the state filter after its
 * update (and into every filter of the sensor FDI bank after its update), the bias
 * filter and the aiding tests advance, and their flags take part in the change test
 * (observers.aiding, docs/sensor_faults.md §4). aid NULL: no aiding data this sample
 * (nothing of the aiding runs, as in Python); with aiding off aid is ignored. A
 * non-finite fix or heading is not fused (not an error). dual_ekf_core_step is this
 * with aid NULL. */
int dual_ekf_core_step_aided(dual_ekf_core *core, const double y[6], const double u[3],
                             const dual_ekf_aid *aid, auvftc_err *err);

#endif /* DUAL_EKF_CORE_H */
