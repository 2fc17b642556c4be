"""The C cores of the standalone FMUs (src/auvftc/standalone/c: plant_core,
actuator_faults_core, sensor_faults_core) against the Python library objects they mirror.

The cores are compiled with the system compiler into one shared library (with the plant's
compiled RK4 kernel, src/auvftc/model/kernel/plant_rk4.c, and the random streams,
auvftc_random.c) together with a small test-only shim (SHIM below: entry
points taking flat arrays, so no ctypes mirror of the core structs is needed) and driven
through ctypes. Long runs are compared with ``==`` on the bits (tobytes): the RK4 plant and
both fault blocks are bit for bit; the plant's DOP853 (integrator = solve_ivp) agrees with
scipy's to 1e-9 relative over 60 s. Invalid parameters are compared with the messages the
Python FMUs (fmus/*.py, instantiated in process) give; a refused call must leave the core's
state (its bytes) unchanged.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from auvftc.errors import AuvftcError
from auvftc.model import disturbances as dist
from auvftc.model import sensor_faults as sfm
from auvftc.model.faults import ActuatorFault, apply_faults, effectiveness
from auvftc.model.kernel import pack_vehicle
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import VehicleParams, load_vehicle

ROOT = Path(__file__).resolve().parents[1]
CDIR = ROOT / "src" / "auvftc" / "standalone" / "c"
KERNEL = ROOT / "src" / "auvftc" / "model" / "kernel"
FMUS = ROOT / "fmus"
CFLAGS = ["-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-fno-math-errno"]

SHIM = r"""
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include "plant_core.h"
#include "actuator_faults_core.h"
#include "sensor_faults_core.h"

static int done(int rc, const auvftc_err *e, char *msg)
{
    memcpy(msg, rc ? e->text : "", rc ? AUVFTC_ERR_LEN : 1);
    return rc;
}

int t_sizes(int *out)
{
    out[0] = (int)sizeof(auvftc_plant);
    out[1] = (int)sizeof(auvftc_actuator_faults);
    out[2] = (int)sizeof(auvftc_sensor_faults);
    return 0;
}

/* ---- plant ---- */
/* c: x0 6, meas_std 6, drift_sigma, drift_bound, drift0 2, current 2, process_std 3,
 *    max_step, rtol, atol (24); ints: meas_noise, integrator, max_substeps;
 * v: M 9, D_lin 9, D_quad 3, tau_min 3, tau_max 3, r_max, psi_max (29) */
int t_plant_init(void *p, const double *c, const int *ints, unsigned int seed,
                 const double *v, char *msg)
{
    auvftc_plant_config cfg;
    auvftc_vehicle veh;
    auvftc_err e;
    auvftc_plant_default_config(&cfg);
    memcpy(cfg.x0, c, 6 * sizeof(double));
    memcpy(cfg.meas_std, c + 6, 6 * sizeof(double));
    cfg.drift_sigma = c[12];
    cfg.drift_bound = c[13];
    memcpy(cfg.drift0, c + 14, 2 * sizeof(double));
    memcpy(cfg.current, c + 16, 2 * sizeof(double));
    memcpy(cfg.process_std, c + 18, 3 * sizeof(double));
    cfg.max_step = c[21];
    cfg.rtol = c[22];
    cfg.atol = c[23];
    cfg.meas_noise = ints[0];
    cfg.integrator = ints[1];
    cfg.max_substeps = ints[2];
    cfg.seed = seed;
    memcpy(veh.M, v, 9 * sizeof(double));
    memcpy(veh.D_lin, v + 9, 9 * sizeof(double));
    memcpy(veh.D_quad, v + 18, 3 * sizeof(double));
    memcpy(veh.tau_min, v + 21, 3 * sizeof(double));
    memcpy(veh.tau_max, v + 24, 3 * sizeof(double));
    veh.r_max = v[27];
    veh.psi_max = v[28];
    return done(auvftc_plant_init((auvftc_plant *)p, &cfg, &veh, &e), &e, msg);
}

int t_plant_step(void *p, const double *tau, double h, char *msg)
{
    auvftc_err e;
    return done(auvftc_plant_step((auvftc_plant *)p, tau, h, &e), &e, msg);
}

void t_plant_reset(void *p) { auvftc_plant_reset((auvftc_plant *)p); }

/* t, x 6, y 6, d_c 3, w 3 (19) */
void t_plant_out(const void *vp, double *out)
{
    const auvftc_plant *p = (const auvftc_plant *)vp;
    out[0] = p->t;
    memcpy(out + 1, p->x, 6 * sizeof(double));
    memcpy(out + 7, p->y, 6 * sizeof(double));
    memcpy(out + 13, p->d_c, 3 * sizeof(double));
    memcpy(out + 16, p->w, 3 * sizeof(double));
}

void t_plant_veh(const void *vp, double *out)
{
    memcpy(out, ((const auvftc_plant *)vp)->veh, 24 * sizeof(double));
}

int t_plant_integrator(const char *s, int *out, char *msg)
{
    auvftc_err e;
    return done(auvftc_plant_integrator_from_string(s, out, &e), &e, msg);
}

/* ---- actuator faults ---- */
/* p: gamma 3, lock_value 3, onset 3, ramp 3, tau_min 3, tau_max 3 (18) */
int t_af_init(void *af, const int *types, const int *sides, const double *p,
              const double *tau0, char *msg)
{
    auvftc_actuator_faults_config cfg;
    auvftc_err e;
    int i;
    for (i = 0; i < 3; i++) {
        cfg.type[i] = types[i];
        cfg.hardover[i] = sides[i];
        cfg.gamma[i] = p[i];
        cfg.lock_value[i] = p[3 + i];
        cfg.onset[i] = p[6 + i];
        cfg.ramp[i] = p[9 + i];
        cfg.tau_min[i] = p[12 + i];
        cfg.tau_max[i] = p[15 + i];
    }
    return done(auvftc_actuator_faults_init((auvftc_actuator_faults *)af, &cfg, tau0, &e),
                &e, msg);
}

/* out: tau 3, gamma_true 3 */
int t_af_step(void *vaf, const double *tau_cmd, double t, double *out, char *msg)
{
    auvftc_actuator_faults *af = (auvftc_actuator_faults *)vaf;
    auvftc_err e;
    int rc = auvftc_actuator_faults_step(af, tau_cmd, t, &e);
    memcpy(out, af->tau, 3 * sizeof(double));
    memcpy(out + 3, af->gamma_true, 3 * sizeof(double));
    return done(rc, &e, msg);
}

void t_af_out(const void *vaf, double *out)
{
    const auvftc_actuator_faults *af = (const auvftc_actuator_faults *)vaf;
    memcpy(out, af->tau, 3 * sizeof(double));
    memcpy(out + 3, af->gamma_true, 3 * sizeof(double));
}

int t_af_type(const char *s, int index, int *out, char *msg)
{
    auvftc_err e;
    return done(auvftc_fault_type_from_string(s, index, out, &e), &e, msg);
}

int t_af_side(const char *s, int index, int *out, char *msg)
{
    auvftc_err e;
    return done(auvftc_hardover_side_from_string(s, index, out, &e), &e, msg);
}

/* ---- sensor faults ---- */
/* p: onset 6, magnitude 6, rate 6, duration 6, meas_std 6 (30) */
int t_sf_init(void *sf, const int *types, const double *p, unsigned int seed,
              const double *y0, char *msg)
{
    auvftc_sensor_faults_config cfg;
    auvftc_err e;
    int i;
    for (i = 0; i < 6; i++) {
        cfg.type[i] = types[i];
        cfg.onset[i] = p[i];
        cfg.magnitude[i] = p[6 + i];
        cfg.rate[i] = p[12 + i];
        cfg.duration[i] = p[18 + i];
        cfg.meas_std[i] = p[24 + i];
    }
    cfg.seed = seed;
    return done(auvftc_sensor_faults_init((auvftc_sensor_faults *)sf, &cfg, y0, &e), &e,
                msg);
}

/* out: y 6, signal 6, active 6 (as 0/1) */
int t_sf_step(void *vsf, const double *y_true, double t, double *out, char *msg)
{
    auvftc_sensor_faults *sf = (auvftc_sensor_faults *)vsf;
    auvftc_err e;
    int rc = auvftc_sensor_faults_step(sf, y_true, t, &e), i;
    memcpy(out, sf->y, 6 * sizeof(double));
    memcpy(out + 6, sf->signal, 6 * sizeof(double));
    for (i = 0; i < 6; i++) out[12 + i] = sf->active[i];
    return done(rc, &e, msg);
}

int t_sf_type(const char *s, int channel, int *out, char *msg)
{
    auvftc_err e;
    return done(auvftc_sensor_fault_type_from_string(s, channel, out, &e), &e, msg);
}
"""

D = ctypes.POINTER(ctypes.c_double)
I = ctypes.POINTER(ctypes.c_int)
VP, CP, DBL, INT, UINT = (ctypes.c_void_p, ctypes.c_char_p, ctypes.c_double, ctypes.c_int,
                          ctypes.c_uint)
SIGNATURES = {
    "t_sizes": ([I], INT),
    "t_plant_init": ([VP, D, I, UINT, D, CP], INT),
    "t_plant_step": ([VP, D, DBL, CP], INT),
    "t_plant_reset": ([VP], None),
    "t_plant_out": ([VP, D], None),
    "t_plant_veh": ([VP, D], None),
    "t_plant_integrator": ([CP, I, CP], INT),
    "t_af_init": ([VP, I, I, D, D, CP], INT),
    "t_af_step": ([VP, D, DBL, D, CP], INT),
    "t_af_out": ([VP, D], None),
    "t_af_type": ([CP, INT, I, CP], INT),
    "t_af_side": ([CP, INT, I, CP], INT),
    "t_sf_init": ([VP, I, D, UINT, D, CP], INT),
    "t_sf_step": ([VP, D, DBL, D, CP], INT),
    "t_sf_type": ([CP, INT, I, CP], INT),
}


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the standalone C cores cannot be compiled")
    if not (CDIR / "auvftc_random.c").is_file():
        pytest.skip("src/auvftc/standalone/c/auvftc_random.c is missing")
    out = tmp_path_factory.mktemp("cores")
    shim = out / "shim.c"
    shim.write_text(SHIM, encoding="utf-8")
    so = out / "libcores.so"
    sources = [CDIR / "plant_core.c", CDIR / "actuator_faults_core.c",
               CDIR / "sensor_faults_core.c", CDIR / "auvftc_random.c",
               CDIR / "auvftc_pyfmt.c", CDIR / "auvftc_core.c",
               KERNEL / "plant_rk4.c", shim]
    cmd = [gcc, *CFLAGS, f"-I{CDIR}", f"-I{KERNEL}", "-o", str(so),
           *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    # the cores compile without a warning (auvftc_core.h is not ours to judge here)
    ours = [line for line in proc.stderr.splitlines()
            if "warning" in line and "_core.c" in line]
    assert not ours, proc.stderr
    dll = ctypes.CDLL(str(so))
    for name, (args, res) in SIGNATURES.items():
        fn = getattr(dll, name)
        fn.argtypes, fn.restype = args, res
    sizes = (ctypes.c_int * 3)()
    dll.t_sizes(sizes)
    dll.sizes = tuple(sizes)
    return dll


def dptr(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a, a.ctypes.data_as(D)


def iarr(values):
    return (ctypes.c_int * len(values))(*values)


def msgbuf():
    return ctypes.create_string_buffer(1024)


def bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


@functools.cache
def load_fmu_class(name):
    spec = importlib.util.spec_from_file_location(f"_standalone_test_{name}",
                                                  FMUS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, name)


def fmu_config_error(slave) -> str:
    """The message the Python FMU gives for its parameters (without the slave's
    'invalid parameters: ' prefix), '' if they are valid."""
    slave.exit_initialization_mode()
    err = slave._config_error
    if err is None:
        return ""
    assert err.startswith("invalid parameters: "), err
    return err.removeprefix("invalid parameters: ")


# ---- the plant -------------------------------------------------------------------------

COUPLED = VehicleParams(name="coupled", M=np.array([[210.0, 0, 0], [0, 260.0, -31.5],
                                                     [0, -31.5, 83.0]]),
                        D_lin=np.array([[170.0, 0, 0], [0, 100.0, 12.0], [0, 9.0, 50.0]]),
                        D_quad=np.array([25.0, 40.0, 12.0]),
                        tau_min=np.array([-400.0, -400.0, -100.0]),
                        tau_max=np.array([400.0, 400.0, 100.0]))


def vehicle_flat(p: VehicleParams) -> np.ndarray:
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), p.D_quad, p.tau_min, p.tau_max,
                           [p.r_max, p.psi_max]])


def config_flat(cfg: PlantConfig):
    c = np.concatenate([cfg.x0, cfg.meas_std, [cfg.drift_sigma, cfg.drift_bound], cfg.drift0,
                        cfg.current, cfg.process_std, [cfg.max_step, cfg.rtol, cfg.atol]])
    ints = [int(cfg.meas_noise), ("rk4", "solve_ivp").index(cfg.integrator),
            int(cfg.max_substeps)]
    return c, ints


class CPlant:
    """The C plant core, driven like auvftc.model.plant.Plant."""

    def __init__(self, lib, params: VehicleParams, cfg: PlantConfig):
        self.lib = lib
        self.buf = ctypes.create_string_buffer(lib.sizes[0])
        c, ints = config_flat(cfg)
        self._c, cp = dptr(c)
        self._v, vp = dptr(vehicle_flat(params))
        msg = msgbuf()
        rc = lib.t_plant_init(self.buf, cp, iarr(ints), cfg.seed, vp, msg)
        assert rc == 0, msg.value.decode()
        self.read()

    def read(self):
        out = np.empty(19)
        self.lib.t_plant_out(self.buf, out.ctypes.data_as(D))
        self.t, self.x, self.y, self.d_c, self.w = (out[0], out[1:7], out[7:13],
                                                    out[13:16], out[16:19])

    def step(self, tau, h):
        _tau, tp = dptr(tau)
        msg = msgbuf()
        rc = self.lib.t_plant_step(self.buf, tp, float(h), msg)
        self.read()
        return rc, msg.value.decode()

    def reset(self):
        self.lib.t_plant_reset(self.buf)
        self.read()

    def veh(self):
        out = np.empty(24)
        self.lib.t_plant_veh(self.buf, out.ctypes.data_as(D))
        return out


def tau_sequence(k: int) -> np.ndarray:
    return np.array([300 * math.sin(0.05 * k) + 40 * math.cos(0.31 * k),
                     200 * math.cos(0.07 * k), 60 * math.sin(0.11 * k + 1.0)])


def same_state(c: CPlant, p: Plant) -> bool:
    return (bits(c.x) == bits(p.x) and bits(c.y) == bits(p.y) and bits(c.d_c) == bits(p.d_c)
            and bits(c.w) == bits(p.w) and c.t == p.t)


PLANT_CASES = {
    "defaults": (load_vehicle(), {}, [0.2]),
    "current_drift_process": (COUPLED, dict(current=(0.3, -0.2), drift_sigma=4.0,
                                            drift_bound=6.0, drift0=(2.0, -1.0),
                                            process_std=(5.0, 4.0, 1.5), seed=12345),
                              [0.2]),
    "no_meas_noise_odd_steps": (COUPLED, dict(meas_noise=False, max_step=0.03,
                                              seed=2 ** 32 - 1, drift_sigma=1.0,
                                              current=(0.0, 0.25)),
                                [0.2, 0.05, 0.37, 0.01, 0.2]),
    "noise_free": (load_vehicle("thesis_text"), dict(meas_noise=False, x0=(1, -2, 0.3, 0.5,
                                                                           -0.1, 0.05)),
                   [0.2]),
}


@pytest.mark.parametrize("case", sorted(PLANT_CASES))
def test_plant_rk4_bit_for_bit(lib, case):
    params, kw, steps = PLANT_CASES[case]
    cfg = PlantConfig(**kw)
    ref = Plant(params, cfg)
    assert ref.kernel == "fast", ref.kernel_note
    c = CPlant(lib, params, cfg)
    assert bits(c.veh()) == bits(pack_vehicle(params))
    assert same_state(c, ref)
    for k in range(300):
        h = steps[k % len(steps)]
        tau = tau_sequence(k) * (params.M[0, 0] / 200.0)
        ref.step(tau, h)
        rc, msg = c.step(tau, h)
        assert rc == 0, msg
        assert same_state(c, ref), (case, k)
    ref.reset()
    c.reset()
    assert same_state(c, ref)


def test_plant_reference_path_bit_for_bit(lib):
    """The Python reference RK4 (the oracle of the compiled kernel) gives the same bits."""
    cfg = PlantConfig(current=(0.2, 0.1), drift_sigma=2.0, process_std=(3.0, 3.0, 1.0),
                      seed=7, kernel="reference")
    ref = Plant(COUPLED, cfg)
    assert ref.kernel == "reference"
    c = CPlant(lib, COUPLED, cfg)
    for k in range(60):
        ref.step(tau_sequence(k), 0.2)
        assert c.step(tau_sequence(k), 0.2)[0] == 0
        assert same_state(c, ref), k


def test_plant_pack_vehicle_bit_for_bit(lib):
    """M^-1 as numpy.linalg.inv computes it (pivoting included: |m23| > m22), zeros'
    signs included."""
    rng = np.random.default_rng(3)
    cfg = PlantConfig()
    n = 0
    while n < 150:
        m11, m22, m33 = rng.uniform(1, 500, 3)
        m23 = rng.uniform(-0.999, 0.999) * math.sqrt(m22 * m33) * (n % 5 != 0)
        p = VehicleParams(name="r", M=np.array([[m11, 0, 0], [0, m22, m23], [0, m23, m33]]),
                          D_lin=np.diag(rng.uniform(0, 100, 3)), D_quad=np.zeros(3),
                          tau_min=-np.ones(3), tau_max=np.ones(3))
        assert bits(CPlant(lib, p, cfg).veh()) == bits(pack_vehicle(p)), p.M.tolist()
        n += 1


def state_bytes(c: CPlant) -> bytes:
    return bytes(c.buf.raw)


def test_plant_step_errors_leave_state(lib):
    params = load_vehicle()
    cfg = PlantConfig(max_substeps=30, drift_sigma=1.0, process_std=(1.0, 1.0, 1.0))
    c = CPlant(lib, params, cfg)
    ref = Plant(params, cfg)
    for k in range(3):
        assert c.step(tau_sequence(k), 0.2)[0] == 0
        ref.step(tau_sequence(k), 0.2)
    before = state_bytes(c)
    cases = [([math.nan, 0, 0], 0.2, "input 'tau.X' = nan is not finite"),
             ([0, math.inf, 0], 0.2, "input 'tau.Y' = inf is not finite"),
             ([0, 0, -math.inf], 0.2, "input 'tau.N' = -inf is not finite"),
             ([0, 0, 0], 0.0, "communication step size 0.0 must be positive and finite"),
             ([0, 0, 0], -0.2, "communication step size -0.2 must be positive and finite"),
             ([0, 0, 0], math.nan, "communication step size nan must be positive and finite"),
             ([0, 0, 0], math.inf, "communication step size inf must be positive and finite")]
    for tau, h, expected in cases:
        rc, msg = c.step(tau, h)
        assert rc != 0 and msg == expected
        assert state_bytes(c) == before
    # the slave's own messages: the C message is what precedes the slave's comment
    Slave = load_fmu_class("AUVPlant")
    assert "input 'tau.X' = nan is not finite: value rejected" in _slave_input_message(
        Slave, "tau.X")
    # too many substeps, and a non-finite state: the plant's own messages
    for tau, h in (([0, 0, 0], 0.31), ([0, 0, 0], 1e10), ([0, 0, 0], 123456789012.0),
                   ([0, 0, 0], 1e30), ([0, 0, 0], 1e308), ([1e300, 1e300, 1e300], 0.2)):
        with pytest.raises(AuvftcError) as exc:
            ref.step(tau, h)
        rc, msg = c.step(tau, h)
        assert rc != 0 and msg == str(exc.value)
        assert state_bytes(c) == before
    # and the plant goes on as if nothing had been asked
    for k in range(3, 10):
        ref.step(tau_sequence(k), 0.3)
        assert c.step(tau_sequence(k), 0.3)[0] == 0
        assert same_state(c, ref)


def _slave_input_message(Slave, name):
    s = Slave(instance_name="t", resources=None)
    var = next(v for v in s.vars.values() if v.name == name)
    var.setter(math.nan)
    return s._bad_inputs[name]


def _plant_slave_case(Slave, setup):
    s = Slave(instance_name="t", resources=None)
    setup(s)
    return s


def _c_plant_from_slave(lib, s):
    """The C core's init on the parameters of a Python AUVPlant slave (inline model)."""
    base = load_vehicle()
    M = np.zeros((3, 3))
    for value, (i, j) in zip(s.M, ((0, 0), (1, 1), (1, 2), (2, 2))):
        M[i, j] = M[j, i] = value
    v = np.concatenate([M.ravel(), s.D, s.D_quad, base.tau_min, base.tau_max,
                        [base.r_max, base.psi_max]])
    drift_sigma, drift_bound, max_step, rtol, atol = s.noise
    c = np.concatenate([s.x0, s.meas_std, [drift_sigma, drift_bound], s.drift0, s.current,
                        s.process_std, [max_step, rtol, atol]])
    integrator = {"rk4": 0, "solve_ivp": 1}[s.integrator]
    _c, cp = dptr(c)
    _v, vp = dptr(v)
    buf = ctypes.create_string_buffer(lib.sizes[0])
    msg = msgbuf()
    rc = lib.t_plant_init(buf, cp, iarr([int(s.meas_noise), integrator, s.max_substeps]),
                          s.seed, vp, msg)
    return rc, msg.value.decode(), bytes(buf.raw)


def _set(attr, index, value):
    def setup(s):
        getattr(s, attr)[index] = value
    return setup


def _set_attr(attr, value):
    return lambda s: setattr(s, attr, value)


def _inline(attr, index, value):
    def setup(s):
        s.inline_model = True
        getattr(s, attr)[index] = value
    return setup


PLANT_BAD = {
    "x0_nan": _set("x0", 2, math.nan),
    "x0_inf": _set("x0", 5, -math.inf),
    "meas_std_nan": _set("meas_std", 0, math.nan),
    "meas_std_negative": _set("meas_std", 4, -1e-3),
    "process_std_negative": _set("process_std", 2, -1.0),
    "both_std_negative": lambda s: (_set("meas_std", 1, -1.0)(s),
                                    _set("process_std", 0, -2.0)(s)),
    "drift0_nan": _set("drift0", 1, math.nan),
    "current_inf": _set("current", 0, math.inf),
    "drift_sigma_negative": _set("noise", 0, -0.5),
    "drift_sigma_nan": _set("noise", 0, math.nan),
    "drift_bound_inf": _set("noise", 1, math.inf),
    "drift_bound_negative": _set("noise", 1, -1.0),
    "drift0_exceeds": lambda s: s.drift0.__setitem__(slice(None), [40.0, 30.000001]),
    "max_step_zero": _set("noise", 2, 0.0),
    "max_step_negative": _set("noise", 2, -0.01),
    "rtol_zero": _set("noise", 3, 0.0),
    "atol_nan": _set("noise", 4, math.nan),
    "max_substeps_zero": _set_attr("max_substeps", 0),
    "max_substeps_negative": _set_attr("max_substeps", -5),
    "mass_zero": _inline("M", 0, 0.0),
    "inertia_nan": _inline("M", 3, math.nan),
    "m23_nan": _inline("M", 2, math.nan),
    "not_positive_definite": _inline("M", 2, 500.0),
    "damping_nan": _inline("D", 4, math.nan),
    "damping_not_dissipative": _inline("D", 4, -150.0),
    "damping_symmetric_part_indefinite": _inline("D", 1, 400.0),
    "d_quad_negative": _inline("D_quad", 1, -1.0),
    "d_quad_inf": _inline("D_quad", 2, math.inf),
}


@pytest.mark.parametrize("case", sorted(PLANT_BAD))
def test_plant_invalid_parameters(lib, case):
    Slave = load_fmu_class("AUVPlant")
    s = _plant_slave_case(Slave, PLANT_BAD[case])
    expected = fmu_config_error(s)
    assert expected, f"{case}: the Python FMU accepts it"
    s2 = _plant_slave_case(Slave, PLANT_BAD[case])
    rc, msg, state = _c_plant_from_slave(lib, s2)
    assert rc != 0
    if "(eigenvalues" in expected:   # LAPACK's last digits are not ours
        expected = expected[:expected.index("(eigenvalues")]
        assert msg.startswith(expected), msg
    else:
        assert msg == expected
    assert state == bytes(len(state)), "a refused init wrote into the state"


def test_plant_valid_inline_parameters_accepted(lib):
    Slave = load_fmu_class("AUVPlant")
    s = _plant_slave_case(Slave, lambda s: (setattr(s, "inline_model", True),
                                            s.M.__setitem__(2, 20.0),
                                            s.D.__setitem__(5, 3.0)))
    assert fmu_config_error(s) == ""
    rc, msg, _ = _c_plant_from_slave(lib, s)
    assert rc == 0, msg


def test_plant_integrator_choice(lib):
    out = ctypes.c_int(-1)
    msg = msgbuf()
    assert lib.t_plant_integrator(b"rk4", ctypes.byref(out), msg) == 0 and out.value == 0
    assert lib.t_plant_integrator(b"solve_ivp", ctypes.byref(out), msg) == 0
    assert out.value == 1
    Slave = load_fmu_class("AUVPlant")
    for bad in ("RK4", "euler", "it's", ""):
        s = Slave(instance_name="t", resources=None)
        s.integrator = bad
        assert lib.t_plant_integrator(bad.encode(), ctypes.byref(out), msg) != 0
        assert msg.value.decode() == fmu_config_error(s)


# ---- the actuator faults -----------------------------------------------------------------

FAULT_TYPES = ("none", "loe", "float", "lock", "hardover")
SIDES = ("max", "min")
LIMITS = (np.array([-400.0, -400.0, -100.0]), np.array([400.0, 400.0, 100.0]))


class CActuatorFaults:
    def __init__(self, lib, faults, tau_min, tau_max, tau0=None):
        self.lib = lib
        self.buf = ctypes.create_string_buffer(lib.sizes[1])
        self.rc, self.msg = self.init(faults, tau_min, tau_max, tau0)

    def init(self, faults, tau_min, tau_max, tau0=None):
        p = np.concatenate([[f.gamma for f in faults], [f.lock_value for f in faults],
                            [f.onset for f in faults], [f.ramp for f in faults],
                            tau_min, tau_max])
        return self.init_raw([FAULT_TYPES.index(f.type) for f in faults],
                             [SIDES.index(f.hardover) for f in faults], p, tau0)

    def init_raw(self, types, sides, p, tau0=None):
        self._p, pp = dptr(p)
        msg = msgbuf()
        if tau0 is None:
            rc = self.lib.t_af_init(self.buf, iarr(types), iarr(sides), pp, None, msg)
        else:
            self._t0, tp = dptr(tau0)
            rc = self.lib.t_af_init(self.buf, iarr(types), iarr(sides), pp, tp, msg)
        return rc, msg.value.decode()

    def step(self, tau_cmd, t):
        _a, tp = dptr(tau_cmd)
        out = np.empty(6)
        msg = msgbuf()
        rc = self.lib.t_af_step(self.buf, tp, float(t), out.ctypes.data_as(D), msg)
        return rc, msg.value.decode(), out[:3], out[3:]


FAULT_SETS = {
    "abrupt_each_type": (ActuatorFault("loe", gamma=0.4, onset=10.0),
                         ActuatorFault("lock", lock_value=-123.4, onset=20.0),
                         ActuatorFault("hardover", hardover="min", onset=30.2)),
    "ramped": (ActuatorFault("loe", gamma=0.3, onset=5.0, ramp=7.3),
               ActuatorFault("float", onset=12.4, ramp=3.0),
               ActuatorFault("hardover", hardover="max", onset=0.0, ramp=11.1)),
    "lock_ramped_none": (ActuatorFault("lock", lock_value=250.0, onset=8.0, ramp=2.5),
                         ActuatorFault("none", onset=1.0, ramp=1.0),
                         ActuatorFault("loe", gamma=1.0, onset=0.0)),
    "float_at_zero": (ActuatorFault("float"), ActuatorFault("loe", gamma=1e-3, onset=59.8),
                      ActuatorFault("lock", lock_value=0.0, onset=0.4, ramp=0.2)),
}


@pytest.mark.parametrize("case", sorted(FAULT_SETS))
def test_actuator_faults_bit_for_bit(lib, case):
    faults = FAULT_SETS[case]
    tau_min, tau_max = LIMITS
    c = CActuatorFaults(lib, faults, tau_min, tau_max, tau0=tau_sequence(0))
    assert c.rc == 0, c.msg
    # configure: tau from the inputs at t = 0, gamma_true 1
    rc, _msg, tau, gam = c.step(tau_sequence(0), 0.0)
    assert rc == 0
    t = 0.0
    for k in range(300):      # t accumulated as a host does: onsets on the step grid
        tau_cmd = tau_sequence(k) * 1.7
        rc, msg, tau, gam = c.step(tau_cmd, t)
        assert rc == 0, msg
        assert bits(tau) == bits(apply_faults(tau_cmd, t, faults, tau_min, tau_max)), k
        assert bits(gam) == bits(effectiveness(t, faults)), k
        t += 0.2


def test_actuator_faults_init_outputs(lib):
    """After init the outputs are those of the Python FMU's configure (tau from the
    inputs at t = 0, gamma_true 1), then its doStep."""
    faults = FAULT_SETS["float_at_zero"]
    Slave = load_fmu_class("ActuatorFaults")
    s = Slave(instance_name="t", resources=None)
    for i, f in enumerate(faults):
        s.types[i], s.sides[i] = f.type, f.hardover
        s.gamma[i], s.lock_value[i], s.onset[i], s.ramp[i] = (f.gamma, f.lock_value,
                                                               f.onset, f.ramp)
    s.tau_cmd[:] = [10.0, -20.0, 3.0]
    assert fmu_config_error(s) == ""
    c = CActuatorFaults(lib, faults, s.tau_min, s.tau_max, tau0=s.tau_cmd)
    assert c.rc == 0, c.msg
    out = np.empty(6)
    lib.t_af_out(c.buf, out.ctypes.data_as(D))
    assert bits(out[:3]) == bits(s.tau) and bits(out[3:]) == bits(s.gamma_true)
    s.step(12.3, 0.2)
    rc, _m, tau, gam = c.step(s.tau_cmd, 12.3)
    assert rc == 0 and bits(tau) == bits(s.tau) and bits(gam) == bits(s.gamma_true)


def _af_slave(Slave, setup):
    s = Slave(instance_name="t", resources=None)
    setup(s)
    return s


def _af_c_from_slave(lib, s):
    c = CActuatorFaults.__new__(CActuatorFaults)
    c.lib = lib
    c.buf = ctypes.create_string_buffer(lib.sizes[1])
    types, sides = [], []
    for i in range(3):
        out = ctypes.c_int(-1)
        msg = msgbuf()
        if lib.t_af_type(s.types[i].encode(), i + 1, ctypes.byref(out), msg):
            return 1, msg.value.decode(), c
        types.append(out.value)
        if lib.t_af_side(s.sides[i].encode(), i + 1, ctypes.byref(out), msg):
            return 1, msg.value.decode(), c
        sides.append(out.value)
    p = np.concatenate([s.gamma, s.lock_value, s.onset, s.ramp, s.tau_min, s.tau_max])
    rc, msg = c.init_raw(types, sides, p, s.tau_cmd)
    return rc, msg, c


AF_BAD = {
    "type": lambda s: s.types.__setitem__(1, "stuck"),
    "side": lambda s: s.sides.__setitem__(2, "left"),
    "onset_negative": _set("onset", 0, -1.0),
    "onset_nan": _set("onset", 2, math.nan),
    "ramp_inf": _set("ramp", 1, math.inf),
    "ramp_negative": _set("ramp", 1, -0.1),
    "lock_value_inf": _set("lock_value", 0, math.inf),
    "gamma_above_one": _set("gamma", 1, 1.5),
    "gamma_negative": _set("gamma", 0, -0.2),
    "loe_gamma_zero": lambda s: (s.types.__setitem__(0, "loe"), _set("gamma", 0, 0.0)(s)),
    "tau_limits_order": _set("tau_min", 1, 500.0),
    "tau_limit_inf": _set("tau_max", 2, math.inf),
    "tau_limit_nan": _set("tau_min", 0, math.nan),
    "lock_outside": lambda s: (s.types.__setitem__(2, "lock"),
                               _set("lock_value", 2, 100.5)(s)),
}


@pytest.mark.parametrize("case", sorted(AF_BAD))
def test_actuator_faults_invalid_parameters(lib, case):
    Slave = load_fmu_class("ActuatorFaults")
    expected = fmu_config_error(_af_slave(Slave, AF_BAD[case]))
    assert expected
    rc, msg, c = _af_c_from_slave(lib, _af_slave(Slave, AF_BAD[case]))
    assert rc != 0 and msg == expected
    assert c.buf.raw == bytes(len(c.buf.raw))


def test_actuator_faults_bad_input_leaves_state(lib):
    faults = FAULT_SETS["ramped"]
    c = CActuatorFaults(lib, faults, *LIMITS)
    assert c.step(tau_sequence(1), 6.0)[0] == 0
    before = c.buf.raw
    rc, msg, _t, _g = c.step([0.0, math.nan, 0.0], 6.2)
    assert rc != 0 and msg == "input 'tau_cmd.Y' = nan is not finite"
    assert c.buf.raw == before
    Slave = load_fmu_class("ActuatorFaults")
    assert _slave_input_message(Slave, "tau_cmd.Y").startswith(msg + ": value rejected")


# ---- the sensor faults -------------------------------------------------------------------

SENSOR_TYPES = ("none", "bias", "drift", "freeze", "noise", "outlier")


class CSensorFaults:
    def __init__(self, lib):
        self.lib = lib
        self.buf = ctypes.create_string_buffer(lib.sizes[2])

    def init(self, types, onset, magnitude, rate, duration, meas_std, seed, y0=None):
        p = np.concatenate([onset, magnitude, rate, duration, meas_std]).astype(float)
        self._p, pp = dptr(p)
        msg = msgbuf()
        y0p = None
        if y0 is not None:
            self._y0, y0p = dptr(y0)
        rc = self.lib.t_sf_init(self.buf, iarr(types), pp, seed, y0p, msg)
        return rc, msg.value.decode()

    def step(self, y_true, t):
        _a, yp = dptr(y_true)
        out = np.empty(18)
        msg = msgbuf()
        rc = self.lib.t_sf_step(self.buf, yp, float(t), out.ctypes.data_as(D), msg)
        return rc, msg.value.decode(), out[:6], out[6:12], out[12:] != 0


SENSOR_SETS = {
    "each_type": ([sfm.SensorFault("bias", onset=3.0, magnitude=0.7, duration=20.0),
                   sfm.SensorFault("drift", onset=10.2, magnitude=-0.05),
                   sfm.SensorFault("freeze", onset=5.0, duration=7.0),
                   sfm.SensorFault("noise", onset=2.0, magnitude=8.0),
                   sfm.SensorFault("outlier", onset=0.0, magnitude=0.5, rate=0.3),
                   sfm.SensorFault("none")], 0),
    "repeated_freeze_and_noise": ([sfm.SensorFault("freeze", onset=0.0, duration=0.6),
                                   sfm.SensorFault("noise", onset=1.0, magnitude=1.0),
                                   sfm.SensorFault("outlier", magnitude=2.0, rate=1.0),
                                   sfm.SensorFault("outlier", magnitude=0.0, rate=0.5,
                                                   onset=30.0, duration=10.0),
                                   sfm.SensorFault("noise", magnitude=3.5, onset=12.0),
                                   sfm.SensorFault("bias", magnitude=-1e-3, onset=59.8)],
                                  2 ** 32 - 1),
}


@pytest.mark.parametrize("case", sorted(SENSOR_SETS))
def test_sensor_faults_bit_for_bit(lib, case):
    faults, seed = SENSOR_SETS[case]
    meas_std = np.array(dist.MEAS_STD_THESIS) * np.array([1, 2, 1, 3, 1, 0.5])
    c = CSensorFaults(lib)
    rc, msg = c.init([SENSOR_TYPES.index(f.type) for f in faults],
                     [f.onset for f in faults], [f.magnitude for f in faults],
                     [f.rate for f in faults], [f.duration for f in faults], meas_std, seed)
    assert rc == 0, msg
    state = sfm.initial_state(seed)
    t = 0.0
    rng = np.random.default_rng(11)
    for k in range(300):
        y_true = rng.normal(size=6) * [10, 10, 1, 1, 1, 0.3]
        y, f, active, state = sfm.apply_sensor_faults(y_true, t, faults, meas_std, state)
        rc, msg, cy, cf, cact = c.step(y_true, t)
        assert rc == 0, msg
        assert bits(cy) == bits(y) and bits(cf) == bits(f), k
        assert (cact == active).all(), k
        t += 0.2


def _sf_slave(Slave, setup):
    s = Slave(instance_name="t", resources=None)
    setup(s)
    return s


def _sf_c_from_slave(lib, s):
    c = CSensorFaults(lib)
    types = []
    for i in range(6):
        out = ctypes.c_int(-1)
        msg = msgbuf()
        if lib.t_sf_type(s.types[i].encode(), i, ctypes.byref(out), msg):
            return 1, msg.value.decode(), c
        types.append(out.value)
    rc, msg = c.init(types, s.onset, s.magnitude, s.rate, s.duration, s.meas_std, s.seed,
                     s.y_true)
    return rc, msg, c


SF_BAD = {
    "type": lambda s: s.types.__setitem__(3, "stuck"),
    "onset_negative": _set("onset", 1, -2.0),
    "onset_inf": _set("onset", 0, math.inf),
    "duration_zero": _set("duration", 2, 0.0),
    "duration_nan": _set("duration", 5, math.nan),
    "rate_above_one": _set("rate", 4, 1.01),
    "noise_magnitude_below_one": lambda s: (s.types.__setitem__(1, "noise"),
                                            _set("magnitude", 1, 0.5)(s)),
    "outlier_magnitude_negative": lambda s: (s.types.__setitem__(0, "outlier"),
                                             _set("magnitude", 0, -0.5)(s)),
    "bias_magnitude_inf": lambda s: (s.types.__setitem__(2, "bias"),
                                     _set("magnitude", 2, math.inf)(s)),
    "meas_std_negative": _set("meas_std", 3, -0.01),
    "meas_std_nan": _set("meas_std", 5, math.nan),
}


@pytest.mark.parametrize("case", sorted(SF_BAD))
def test_sensor_faults_invalid_parameters(lib, case):
    Slave = load_fmu_class("SensorFaults")
    expected = fmu_config_error(_sf_slave(Slave, SF_BAD[case]))
    assert expected
    rc, msg, c = _sf_c_from_slave(lib, _sf_slave(Slave, SF_BAD[case]))
    assert rc != 0 and msg == expected
    assert c.buf.raw == bytes(len(c.buf.raw))


def test_sensor_faults_errors_leave_state(lib):
    c = CSensorFaults(lib)
    faults = [sfm.SensorFault("bias", magnitude=0.5)] + [
        sfm.SensorFault("bias", magnitude=1e308)] + [sfm.SensorFault()] * 4
    rc, msg = c.init([SENSOR_TYPES.index(f.type) for f in faults], [0.0] * 6,
                     [f.magnitude for f in faults], [0.0] * 6, [math.inf] * 6,
                     dist.MEAS_STD_THESIS, 5)
    assert rc == 0, msg
    assert c.step(np.zeros(6), 0.0)[0] == 0
    before = c.buf.raw
    rc, msg, *_ = c.step([0.0, 0.0, math.inf, 0, 0, 0], 0.2)
    assert rc != 0 and msg == "input 'y_true.psi' = inf is not finite"
    assert c.buf.raw == before
    # a faulty measurement that is not finite (bias 1e308 on 1e308): the FMU's message
    y_true = np.array([0.0, 1e308, 0, 0, 0, 0])
    Slave = load_fmu_class("SensorFaults")
    s = Slave(instance_name="t", resources=None)
    s.types[:2] = ["bias", "bias"]
    s.magnitude[:2] = [0.5, 1e308]
    s.seed = 5
    s.configure()
    s.step(0.0, 0.2)
    s.y_true[:] = y_true
    with pytest.raises(AuvftcError) as exc, np.errstate(over="ignore"):
        s.step(0.4, 0.2)
    rc, msg, *_ = c.step(y_true, 0.4)
    assert rc != 0 and msg == str(exc.value)
    assert c.buf.raw == before


def test_sensor_fault_type_choice(lib):
    out = ctypes.c_int(-1)
    msg = msgbuf()
    for i, name in enumerate(SENSOR_TYPES):
        assert lib.t_sf_type(name.encode(), 2, ctypes.byref(out), msg) == 0
        assert out.value == i
    assert lib.t_sf_type(b"Bias", 2, ctypes.byref(out), msg) != 0
    assert msg.value.decode() == ("parameter 'fault.psi.type' must be one of none, bias, "
                                  "drift, freeze, noise, outlier; got 'Bias'")


# ---- the plant with solve_ivp (DOP853) ------------------------------------------------------

@pytest.mark.parametrize("current", [(0.0, 0.0), (0.3, -0.2)])
def test_plant_dop853_matches_solve_ivp(lib, current):
    """DOP853 in C against the Python plant's scipy DOP853 over 60 s: 1e-9 relative (not
    bit for bit: numpy sums the stages with BLAS); the disturbances stay bit for bit."""
    cfg = PlantConfig(integrator="solve_ivp", current=current, drift_sigma=2.0,
                      process_std=(4.0, 4.0, 1.0), seed=3)
    ref = Plant(COUPLED, cfg)
    c = CPlant(lib, COUPLED, cfg)
    worst = 0.0
    for k in range(300):
        tau = tau_sequence(k)
        ref.step(tau, 0.2)
        rc, msg = c.step(tau, 0.2)
        assert rc == 0, msg
        worst = max(worst, float(np.max(np.abs(c.x - ref.x) / np.maximum(np.abs(ref.x), 1.0))))
        assert bits(c.d_c) == bits(ref.d_c) and bits(c.w) == bits(ref.w) and c.t == ref.t
        np.testing.assert_allclose(c.y, ref.y, rtol=1e-9, atol=1e-9)
    assert worst < 1e-9, worst


def test_plant_dop853_refusals(lib):
    """The Python plant's solve_ivp refusals, same messages, state unchanged."""
    cfg = PlantConfig(integrator="solve_ivp", max_substeps=3)
    ref = Plant(COUPLED, cfg)
    c = CPlant(lib, COUPLED, cfg)
    before = state_bytes(c)
    # scipy's step size underflows: 'did not advance'
    tau = [1e300, 1e300, 1e300]
    with pytest.raises(AuvftcError) as exc, np.errstate(all="ignore"):
        ref.step(tau, 0.2)
    rc, msg = c.step(tau, 0.2)
    assert rc != 0 and msg == str(exc.value)
    assert state_bytes(c) == before
    # more than max_substeps DOP853 steps; the time reached is the solver's to 1e-6: the
    # step sizes follow error norms that are differences of near-equal stage sums, whose
    # rounding (BLAS in numpy, index order here) shows at about 1e-8 relative
    with pytest.raises(AuvftcError) as exc:
        ref.step(tau_sequence(3), 5.0)
    rc, msg = c.step(tau_sequence(3), 5.0)
    assert rc != 0
    head, reached = str(exc.value).split("reached only t + ")
    c_head, c_reached = msg.split("reached only t + ")
    assert c_head == head
    assert math.isclose(float(c_reached.split(" s:")[0]), float(reached.split(" s:")[0]),
                        rel_tol=1e-6)
    assert c_reached.split(" s:")[1] == reached.split(" s:")[1]
    assert state_bytes(c) == before
    # and on with a step that is within the bound
    ref.step(tau_sequence(3), 0.2)
    assert c.step(tau_sequence(3), 0.2)[0] == 0
    np.testing.assert_allclose(c.x, ref.x, rtol=1e-12, atol=1e-15)
