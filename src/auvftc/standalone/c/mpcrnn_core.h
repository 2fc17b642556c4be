/* The MPCRNN unit's core (auvftc_core.h): one sample of the MPC-NPL / MPC-RNN controller
 * (auvftc.controllers.mpc.MPCNPL.step through Controller.step, controllers/base.py) in C,
 * for the standalone MPCRNN FMU (fmi/units.py ControllerSlave; docs/fmus.md "MPCRNN").
 *
 * What it computes per sample (docs/spec.md §4, §5, §10; docs/controllers.md):
 *   - the input checks of Controller.step (x_hat, gamma_hat, d_hat, Pw_diag, t);
 *   - the information-gated excitation levels (controllers/excitation.py Excitation.update)
 *     and the dither added to the reference (Excitation.add);
 *   - the reference preview r((k + i) Ts), i = 1..N (MPCNPL.reference_preview_fast; off the
 *     sample grid t + i Ts as MPCNPL.reference_preview), its heading alignment
 *     (align_heading, wrap_heading), the DMC offset and the drift feedforward;
 *   - the QP data by mpc_build (src/auvftc/controllers/kernel/mpc_build.c, linked as its own
 *     translation unit), or with linearisation "trajectory" / "trajectory_repeated" by
 *     mpc_build_traj along the shifted previous plan (MPC-NPLT / MPC-NPLPT:
 *     MPCNPL._solve_along_trajectory, docs/spec.md §4), the constraint rows (MPCNPL._problem: input, increment and output
 *     rows), the QP solved by the backend qp_backend names: the network rnn_fast
 *     (src/auvftc/qp/rnn_fast.c, its own translation unit) warm-started from the shifted
 *     previous z (MPCNPL._shift_maps, the z-only shift), or the dense C solvers of
 *     auvftc_qp_dense.h for "daqp" (dual active set, seeded by the shifted z) and "osqp"
 *     (ADMM, warm-started from the shifted x and z: MPCNPL._shifted_warm);
 *   - the applied input, the violation of the applied plan, every fallback of
 *     Controller.step / MPCNPL._step (the last input saturated, the warm start and the DMC
 *     memory dropped) with Python's reasons, and the FMU's status code.
 *
 * Supported: qp_backend = "rnn" (the path the shipped scenario variants run,
 * scenarios/e4_2.toml, default.toml), "osqp" and "daqp" (their C forms in auvftc_qp_dense.c,
 * checked against the pip packages: tests/test_standalone_qp.py); kernel and
 * qp_settings.kernel = "reference" run the same compiled path as "fast" (the Python FMU's
 * numpy oracle agrees with it to the network's tolerance). Refused in mpcrnn_core_init,
 * naming the key: a qp_settings key the backend does not take (or an OSQP / DAQP setting
 * without a C form), N > MPCRNN_N_MAX,
 * Nu > MPCRNN_NU_MAX, more than MPCRNN_WAYPOINTS_MAX waypoints, more than
 * MPCRNN_OMEGAS_MAX excitation frequencies per axis.
 *
 * The configuration is a plain struct with one field per settings key (MPCSettings; the
 * nested tables reference, qp_settings and excitation as sub-structs). The FMI layer fills
 * it generically through mpcrnn_fields (key, type, count, rows, offset, choices, lists'
 * length field), starting from mpcrnn_config_defaults or mpcrnn_config_preset, then
 * validates it with mpcrnn_core_init. Choices are stored as the index of the string in
 * the field's choice list, booleans as 0 / 1. The convention is the one of
 * dual_ekf_core.h (same setters), with variable-length lists in addition.
 *
 * Not computed here: solve_time (the wall time of the step): the core has no clock; the
 * FMI layer measures it around mpcrnn_core_sample and publishes it.
 */
#ifndef MPCRNN_CORE_H
#define MPCRNN_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "auvftc_core.h"
#include "auvftc_qp_dense.h"

/* ---- capacities (init refuses more, naming the key) -------------------------------------- */
#define MPCRNN_N_MAX 100          /* prediction horizon N */
#define MPCRNN_NU_MAX 20          /* control horizon Nu */
#define MPCRNN_WAYPOINTS_MAX 256  /* reference.times / reference.points rows */
#define MPCRNN_OMEGAS_MAX 16      /* excitation.psi_omegas, excitation.xy_omegas */
#define MPCRNN_ND_MAX (3 * MPCRNN_NU_MAX)                       /* decision variables */
/* QP rows: inputs (3 Nu), increments (<= 3 Nu), outputs (2 N: psi and r per sample) */
#define MPCRNN_ROWS_MAX (2 * MPCRNN_ND_MAX + 2 * MPCRNN_N_MAX)

/* ---- configuration (MPCSettings, Setpoint/Cosine/Waypoints, ExcitationSettings) ---------- */

/* choice indices (the strings of mpcrnn_fields[i].choices, in this order) */
enum { MPCRNN_REF_SETPOINT = 0, MPCRNN_REF_COSINE = 1, MPCRNN_REF_WAYPOINTS = 2 };
enum { MPCRNN_QP_RNN = 0, MPCRNN_QP_OSQP = 1, MPCRNN_QP_DAQP = 2 };
enum { MPCRNN_KERNEL_REFERENCE = 0, MPCRNN_KERNEL_FAST = 1 };   /* clib.KERNELS order */
enum { MPCRNN_GATING_MAX = 0, MPCRNN_GATING_PER_CHANNEL = 1 };
enum { MPCRNN_XY_FIXED = 0, MPCRNN_XY_GAMMA_HAT = 1 };
enum { MPCRNN_LIN_POINT = 0, MPCRNN_LIN_TRAJECTORY = 1, MPCRNN_LIN_REPEATED = 2 };

/* reference.* (controllers/reference.py): the fields of all three kinds; `kind` picks */
typedef struct {
    int kind;                          /* choice: setpoint, cosine, waypoints */
    double point[3];                   /* setpoint [m, m, rad] */
    double amplitude[3], omega[3], phase[3], offset[3];   /* cosine (Chapter 4 defaults) */
    int n_waypoints;                   /* entries of times used */
    double times[MPCRNN_WAYPOINTS_MAX];          /* [s], strictly increasing */
    int n_points;                      /* rows of points used (init: == n_waypoints) */
    double points[3 * MPCRNN_WAYPOINTS_MAX];     /* rows [x, y, psi] */
} mpcrnn_reference_config;

/* qp_settings.* : the settings of the backend qp_backend names, each under the name its
 * Python solver takes (the table is free in Python; a key the backend does not take is
 * refused by mpcrnn_core_init, naming it). rnn: qp/rnn.py RNNSolver.DEFAULTS; osqp:
 * OSQPSolver (qp/osqp_backend.py: OSQP's names, polish / warm_start as aliases, kkt_check);
 * daqp: DAQPSolver (qp/daqp_backend.py: primal_tol, dual_tol, iter_limit or its alias
 * max_iter, kkt_check). A key shared by backends (max_iter, polish, kkt_check) takes the
 * backend's default unless given. */
typedef struct {
    double lam, tol;
    int max_iter;                      /* >= 1 */
    double step;                       /* (0, 2), reference integrator only (validated) */
    int adaptive_step;                 /* bool, reference integrator only */
    int check_every;                   /* >= 1 */
    double eps_infeasible;
    int kernel;                        /* choice: reference, fast (reference refused) */
    int polish, shortcut;              /* bool */
    /* osqp (auvftc_qp_dense.h auvftc_osqp_settings) */
    double rho, sigma, alpha, eps_abs, eps_rel, eps_prim_inf, eps_dual_inf, delta;
    double adaptive_rho_tolerance;
    int scaling, adaptive_rho_interval, check_termination, polish_refine_iter;  /* >= 0 */
    int adaptive_rho, check_dualgap, polishing, warm_starting, warm_start, verbose; /* bool */
    double kkt_check;                  /* osqp and daqp; > 0 */
    /* daqp (auvftc_daqp_settings) */
    double primal_tol, dual_tol;
    int iter_limit;
    uint64_t given;                    /* bit i: the i-th qp_settings.* key of the table was
                                          set (mpcrnn_config_set_*); the reset of the table
                                          (a [qp_settings] table in the settings text)
                                          clears it with the defaults */
} mpcrnn_qp_config;

/* excitation.* (controllers/excitation.py ExcitationSettings); empty phases: Schroeder's */
typedef struct {
    int enabled;
    double psi_rms;
    int n_psi_omegas;
    double psi_omegas[MPCRNN_OMEGAS_MAX];
    int n_psi_phases;
    double psi_phases[MPCRNN_OMEGAS_MAX];
    double xy_rms;
    int n_xy_omegas;
    double xy_omegas[MPCRNN_OMEGAS_MAX];
    int n_xy_phases;
    double xy_phases[MPCRNN_OMEGAS_MAX];
    double sd_on, sd_off, ramp_s;
    int gating;                        /* choice: max, per_channel */
    int xy_scale;                      /* choice: fixed, gamma_hat */
    double xy_scale_min;
} mpcrnn_excitation_config;

/* MPCSettings (controllers/settings.py), one field per key; matrices row-major */
typedef struct {
    double Ts;                         /* [s] sample time, > 0 */
    int N, Nu;                         /* horizons, 1 <= Nu <= N */
    double Q[36];                      /* output weight (6 x 6, PSD) */
    double R[9];                       /* increment weight (3 x 3, PD) */
    double u0[3];                      /* u(-1) [N, N, N.m] */
    mpcrnn_reference_config reference;
    int wrap_heading;                  /* bool */
    int model_substeps;                /* [1, 1000] */
    double du_min[3], du_max[3];       /* increment limits (+-inf: none) */
    int output_constraints, dmc_offset, drift_feedforward;   /* bool */
    int qp_backend;                    /* choice: rnn, osqp, daqp */
    mpcrnn_qp_config qp_settings;
    int accept_unconverged;            /* bool */
    mpcrnn_excitation_config excitation;
    int kernel;                        /* choice: reference, fast (reference refused) */
    int linearisation;                 /* choice: point, trajectory, trajectory_repeated */
    int max_linearisations;            /* [1, 100] */
    double linearisation_tol;          /* >= 0, relative to u_max - u_min */
} mpcrnn_config;

/* the field table: what the FMI layer needs to set a field from an FMU parameter or from
 * the TOML `settings` text without knowing the struct */
typedef enum { MPCRNN_REAL = 0, MPCRNN_INT = 1, MPCRNN_BOOL = 2, MPCRNN_CHOICE = 3 } mpcrnn_type;

typedef struct {
    const char *key;              /* settings key as in Python / TOML ("excitation.sd_on") */
    mpcrnn_type type;             /* MPCRNN_REAL: double[count]; the others: int[count] */
    int count;                    /* 1, 3, rows * rows for a matrix, or a list's capacity */
    int rows;                     /* a matrix's order (count = rows * rows), else 0 */
    size_t offset;                /* offsetof(mpcrnn_config, ...) */
    const char *const *choices;   /* MPCRNN_CHOICE: the allowed strings (NULL-terminated) */
    int fmu_parameter;            /* 1: an FMU parameter of its own (a matrix: its diagonal
                                     'Q[i]', a vector: 'u0[i]'); 0: only in the `settings`
                                     text (or, for reference.*, the reference.* parameters
                                     ControllerSlave._reference maps) */
    int list;                     /* 1: a variable-length list of up to count / width
                                     entries (TOML array; may be empty if min_len is 0) */
    int width;                    /* numbers per list entry (3 for reference.points) */
    size_t len_offset;            /* list: offsetof the int holding the number of entries */
} mpcrnn_field;

extern const mpcrnn_field mpcrnn_fields[];
extern const size_t mpcrnn_n_fields;

/* the field of a key (NULL if unknown) */
const mpcrnn_field *mpcrnn_field_find(const char *key);

/* MPCSettings() (the Chapter 4 defaults) */
void mpcrnn_config_defaults(mpcrnn_config *cfg);

/* the defaults with a named preset applied (settings.PRESETS: "E3.1", "E4"); an unknown
 * name: message naming 'preset', cfg unchanged */
int mpcrnn_config_preset(mpcrnn_config *cfg, const char *name, auvftc_err *err);

/* Generic setters through the table (no validation of the value beyond its shape: that is
 * mpcrnn_core_init's). set_real: a real field; a matrix takes count 1 (times I), rows (the
 * diagonal, off-diagonal entries zeroed) or rows * rows (row-major), as
 * config.as_symmetric_matrix; a vector takes its count; a list any count that is a
 * multiple of its width up to its capacity (its length field becomes count / width:
 * reference.n_waypoints for reference.times, reference.n_points for the rows of
 * reference.points; init requires one row per time).
 * set_diag: entry i (0-based) of a real vector, or the diagonal entry (i, i) of a matrix
 * (what the FMU parameter 'Q[i+1]' sets). set_int: an int or bool field (a bool takes
 * 0 / 1 only). set_choice: a choice field by its string. Unknown key or wrong shape:
 * message, nonzero, cfg unchanged. */
int mpcrnn_config_set_real(mpcrnn_config *cfg, const char *key, const double *v, int count,
                           auvftc_err *err);
int mpcrnn_config_set_diag(mpcrnn_config *cfg, const char *key, int i, double v,
                           auvftc_err *err);
int mpcrnn_config_set_int(mpcrnn_config *cfg, const char *key, int v, auvftc_err *err);
int mpcrnn_config_set_choice(mpcrnn_config *cfg, const char *key, const char *v,
                             auvftc_err *err);

/* ---- inputs, outputs, state -------------------------------------------------------------- */

/* the FMU's inputs of one sample (ControllerSlave: x_hat.*, gamma_hat[i], d_hat.x/.y,
 * Pw_diag[i], adapting) */
typedef struct {
    double x_hat[6];              /* [m, m, rad, m/s, m/s, rad/s] */
    double gamma_hat[3];
    double d_hat[2];              /* NED drift force [N] (the third component is 0) */
    double Pw_diag[3];            /* variances of gamma_hat, >= 0 */
    int adapting;                 /* bool */
} mpcrnn_inputs;

/* the outputs of one sample (ControllerOutput as ControllerSlave publishes it) */
typedef struct {
    double tau_cmd[3];            /* u(k) [N, N, N.m] */
    double excitation_level[2];   /* (psi, xy) levels of the dither, 0 with it off */
    double solve_time;            /* always 0 here: the core has no clock (the FMI layer
                                     measures the wall time and overwrites it) */
    double violation;             /* of the applied plan (0: feasible; 0 on a fallback) */
    int qp_iterations;            /* the network's iterations (0 on most fallbacks) */
    int status;                   /* 0 solved, 1 accepted unconverged, 2 fallback */
    int fallback;                 /* bool */
    char status_text[64];         /* Python's ControllerOutput.status: "solved",
                                     "max_iter" or "fallback:<reason>" (the FMU logs it
                                     as a warning when status != 0) */
} mpcrnn_outputs;

typedef struct {
    uint32_t magic;                    /* set by mpcrnn_core_init */
    mpcrnn_config cfg;                 /* validated (Q and R symmetrised, phases filled) */
    /* constants of the controller (MPCNPL.__init__) */
    double veh[24];                    /* mpc_build's vehicle layout (pack_vehicle) */
    double u_min[3], u_max[3];
    double psi_max, r_max;
    double qh[36];                     /* symmetric square root of Q (sqrt_psd) */
    int q_diag;                        /* 1 if qh is diagonal */
    double qp_set[7];                  /* rnn_fast's settings vector (rnn_fast.py) */
    auvftc_osqp_settings osqp;         /* qp_backend "osqp": qp_settings resolved */
    auvftc_daqp_settings daqp;         /* qp_backend "daqp": qp_settings resolved */
    double daqp_kkt_check;             /* DAQPSolver's kkt_check (0: off, its default) */
    int nd, n_du, n_y, m;              /* 3 Nu, increment rows, output rows, all rows */
    int du_rows[MPCRNN_ND_MAX];        /* decision entry of each increment row */
    int zmap[MPCRNN_ROWS_MAX];         /* warm-start shift: new row <- old row (-1: 0) */
    double exc_max_step, exc_snap;     /* Excitation: the level's rate limit per sample */
    double exc_a_psi, exc_a_xy;        /* amplitudes rms sqrt(2 / n) */
    /* state (MPCNPL._reset, Controller, Excitation) */
    double u_prev[3];                  /* u(k-1) */
    int has_warm;
    double warm_z[MPCRNN_ROWS_MAX];    /* the shifted z of the last solve */
    double warm_x[MPCRNN_ND_MAX];      /* the shifted x of the last solve (osqp's warm start;
                                          MPCNPL._shifted_warm) */
    double osqp_rho;                   /* qp_backend "osqp": the rho adaptive rho left, the
                                          next solve's start (OSQPSolver reuses OSQP's
                                          workspace, which keeps it; reset: the setting's) */
    int has_pred_next;
    double pred_next[6];               /* y(k+1|k) of the DMC offset */
    double level[2], target[2];        /* excitation levels (psi, xy) */
    int64_t samples;                   /* samples taken since init */
    mpcrnn_outputs out;                /* the latest sample's outputs */
} mpcrnn_core;

/* Validate cfg as MPCSettings (and MPCNPL / RNNSolver construction) does, messages naming
 * the FMU variable ('N', 'Q[1]'..'Q[6]', 'u0[2]', or 'excitation.sd_on' (in parameter
 * 'settings')), refuse what has no standalone form (see the top of this file), and reset
 * the core (u(-1) = u0, no warm start, excitation off; out.tau_cmd = u0). veh: the
 * vehicle of the `model` parameter. On error core is untouched. */
int mpcrnn_core_init(mpcrnn_core *core, const mpcrnn_config *cfg, const auvftc_vehicle *veh,
                     auvftc_err *err);

/* Controller.reset(): u(-1) = u0, the warm start, DMC memory and excitation levels dropped */
void mpcrnn_core_reset(mpcrnn_core *core);

/* One sample at t_k [s] on the library's axis (ControllerSlave.sample passes
 * startTime + k Ts). The outputs are in core->out. A failed or unconverged optimisation is
 * not an error of the call (out.fallback, out.status 2, out.status_text). Returns nonzero
 * (err naming the input, e.g. 'x_hat.psi', core unchanged) for a non-finite input, a
 * negative Pw_diag, an uninitialised core, or scratch memory that cannot be had. */
int mpcrnn_core_sample(mpcrnn_core *core, double t_k, const mpcrnn_inputs *in,
                       auvftc_err *err);

/* ---- the sample's QP data, for a caller that reads it (the Python MPCNPL) -------------- */

/* The blocks of one sample's scratch (doubles, row-major), in this order: mpc_build's input
 * (x, u(k-1), gamma_hat, d_c, DMC offset: 21) and the heading-aligned reference r_bar
 * (N x 6), mpc_build's output y0 (N x 6, with the DMC offset), Ad (6 x 6), Bd (6 x 3),
 * G (6N x 3Nu), H, f, its work, 2 Rbar, the constraint rows E (m x 3Nu), lower, upper
 * (m; docs/spec.md §4.5), the network's x (3Nu: the applied plan, its first move replaced
 * by the applied one), z (m) and info (qp/rnn_fast.py INFO_KEYS), and QP: the first move
 * as the network returned it (3) and rnn_fast's return code (-1: the network did not run;
 * qp/rnn_fast.py STATUS), and TRAJ, MPC-NPLT's: the plan's inputs U (3Nu), increments
 * (3Nu), nonlinear prediction Y (6N), the saved solution of the previous linearisation
 * (x 3Nu, z m, info), the number of linearisations (1), mpc_build_traj's extra work.
 * Blocks the sample did not reach stay 0. */
enum { MPCRNN_SCR_IN, MPCRNN_SCR_RBAR, MPCRNN_SCR_Y0, MPCRNN_SCR_AD, MPCRNN_SCR_BD,
       MPCRNN_SCR_G, MPCRNN_SCR_H, MPCRNN_SCR_F, MPCRNN_SCR_WORK, MPCRNN_SCR_RBAR2,
       MPCRNN_SCR_E, MPCRNN_SCR_LOWER, MPCRNN_SCR_UPPER, MPCRNN_SCR_DU, MPCRNN_SCR_Z,
       MPCRNN_SCR_INFO, MPCRNN_SCR_QP, MPCRNN_SCR_TRAJ, MPCRNN_SCR_COUNT };

/* the offsets (doubles) of the MPCRNN_SCR_* blocks into off[MPCRNN_SCR_COUNT]; returns the
 * scratch's size in doubles (initialised core) */
size_t mpcrnn_core_scratch_layout(const mpcrnn_core *core, size_t *off);

/* mpcrnn_core_sample with the caller's scratch of mpcrnn_core_scratch_layout doubles (NULL:
 * allocated and freed per call, as mpcrnn_core_sample does); after the call it holds the
 * sample's QP data (above). The scratch is not part of the state. */
int mpcrnn_core_sample_into(mpcrnn_core *core, double t_k, const mpcrnn_inputs *in,
                            double *scratch, auvftc_err *err);

#endif /* MPCRNN_CORE_H */
