"""The peers: do-mpc and CasADi on our E3.1 problems (``peers`` in bench.json;
docs/performance.md, "Peers: do-mpc and CasADi").

The problem is E3.1 (preset "E3.1" of :mod:`auvftc.controllers.settings`: Ts = 0.2 s,
setpoint [2.4, 2, pi/4], Q = 1e4 I6, R = I3, u(-1) = (4, 4, 0), the thesis's x0
[0, 0, pi/15, 0, 0, 0], the default vehicle of models/ and its input limits) for every
(N, Nu) of :attr:`~.common.BenchConfig.peers_N` x ``peers_Nu``. Two peers are built from
the same :class:`~auvftc.model.vehicle.VehicleParams`:

* **do-mpc 5.1.2** (:class:`DoMPCPeer`): a *discrete* do-mpc model whose ``x_next`` is
  one classical RK4 step of f over Ts, f written symbolically in CasADi
  (:func:`casadi_f`: M, M^-1, D_lin, D_quad and C(nu) exactly as
  :func:`auvftc.model.dynamics.f`; no drift, gamma = 1); stage cost
  ``(r - x)'Q(r - x)`` (lterm) and the same at x_N (mterm), so that do-mpc's objective,
  which sums the stage cost over x_0..x_{N-1}, equals ours (eq. 3.2, x_1..x_N) plus the
  constant stage cost of x_0; ``(u_k - u_{k-1})'R(u_k - u_{k-1})`` as do-mpc's rterm
  (``u_{-1}`` is do-mpc's own ``u_prev``: the input it returned last, which the loop
  applies unchanged); the vehicle's input bounds; Nu emulated by **move blocking**:
  equality constraints ``u_k - u_{k-1} = 0`` for k = Nu..N-1 appended to do-mpc's NLP
  through its documented low-level API (``prepare_nlp``, ``nlp_cons``/``nlp_cons_lb``/
  ``nlp_cons_ub``, ``create_nlp``), so the rterm of the blocked moves is zero and the
  decision space is ours. IPOPT (do-mpc's NLP solver; the casadi wheel's, with MUMPS)
  with printing off (``supress_ipopt_output``) and every other setting do-mpc's
  default: IPOPT's default tolerances (tol 1e-8), do-mpc's warm start (the previous
  solution and multipliers, unshifted), SX graph, no code generation (``compile_nlp``
  not used).
* **CasADi QP** (:class:`CasadiQPPeer`): the linearised QP of MPC-NPL
  (:meth:`auvftc.controllers.mpc.MPCNPL.build_problem`) as one CasADi SX Function of
  (x_hat, u(k-1), r_bar) -> (H, f, lower, upper): the free trajectory (N RK4 steps with
  u(k-1) held), A = df/dx and B = df/dtau by CasADi's AD at (x_hat, u(k-1)), the
  zero-order hold as the exponential of the augmented matrix (scaling by 2^-3 and a
  degree-10 Taylor polynomial, then 3 squarings, written in CasADi expressions: the
  casadi wheel has no expm plugin), the step-response G, ``H = 2 (G'Qbar G + Rbar)``,
  ``f = -2 G'Qbar (r_bar - y0)``, the input bounds as increments
  (``u_min - u(k-1) <= Itil du <= u_max - u(k-1)``), solved by ``casadi.conic`` with
  "qrqp" (and "osqp" when the plugin is present), both at CasADi's default settings,
  warm-started from the plan and row multipliers shifted by one sample. The applied
  input is ``u(k-1) + du(k|k)``, not saturated (so the input-limit check sees the
  solver's own answer).

Checks of the formulations (``peers.checks``; every one must hold, or the family is
reported as failed: ``peers.failed``, a loud log line, and ``auvftc bench`` exits 1):

* ``prediction``: do-mpc's own simulator of the discrete model against
  :func:`auvftc.model.dynamics.simulate_inputs` over PREDICTION_STEPS samples of a
  varied input sequence, max |difference| / max(1, max |x|) <= 1e-9;
* ``optimum`` (per case): at the first sample (x0, u(-1) = u0, both cold) do-mpc's
  optimal objective minus the x_0 stage cost against our NMPC's optimal cost (SQP if
  it runs, else LM: ``nmpc_solver`` says which), relative <= 1e-6; beside it, our cost
  of do-mpc's plan (the objectives are the same function) and the largest gap between
  do-mpc's NLP states and :func:`simulate_inputs` of its plan (IPOPT's feasibility);
* ``qp`` (per case, every sample of the qrqp closed loop): CasADi's H and f against
  :meth:`MPCNPL.build_problem` at the same (x_hat, u(k-1)), max |difference| / max |ours|
  <= 1e-9; qrqp's du against DAQP's and our network's (``RNNSolver``, fast kernel) on our
  QP, max |difference| / max(1 N, max |du|) <= 1e-6; osqp's du against DAQP's at every
  sample of its own loop is reported (its default tolerances are 1e-3), not checked.

Timing: every controller in ONE interleaved closed loop per case, each with its own
closed-loop state; the plant is F itself (one RK4 step, no noise, gamma = 1); per sample
each controller is stepped in turn, its whole step timed (``time.process_time`` for CPU,
``time.perf_counter`` for wall), garbage collector off. Controllers (CONTROLLERS):
``mpc-rnn`` (MPCNPL, qp_backend "rnn", kernel "fast"), ``mpc-rnn-nplpt`` (the same with
``linearisation = "trajectory_repeated"``), ``nmpc-lm``, ``nmpc-sqp``, ``do-mpc``,
``casadi-qp-qrqp``, ``casadi-qp-osqp``. A controller that its settings reject, that
raises, that falls back on a short probe, or whose option is accepted but runs bit for
bit as the base controller (not implemented yet) is recorded with
``status = "unavailable: <why>"`` and no times.

Keys (the contract): ``rows`` (controller, N, Nu, cpu_ms_median, cpu_ms_p95,
wall_ms_median, wall_ms_p95, plus status, steps, failures), ``checks``,
``ratio_nmpc_dompc`` (max over the cases of the SQP NMPC's CPU median over do-mpc's)
and ``ratio_nmpc_dompc_cases``, ``ratio_mpcrnn_casadi_qp`` (max over the cases of
MPC-RNN's CPU median over CasADi qrqp's) and ``ratio_mpcrnn_casadi_qp_cases``,
``trajectory_diff_m`` (max over the cases of the largest distance between the SQP
NMPC's and do-mpc's closed-loop positions), ``max_input_violation`` (over every
controller and sample, N or N·m); the LM NMPC's ratio and distance beside them
(``ratio_nmpc_lm_dompc``, ``trajectory_diff_m_lm``, with ``_cases``), the distance
between MPC-RNN's and the qrqp controller's loops (``trajectory_diff_m_mpcrnn_casadi_qp``:
the same QP), ``skipped``, ``failed``, ``cases``, ``steps``, ``conic_plugins``,
``versions``, ``settings`` in words, ``total_s``.
Without do-mpc or casadi the family is skipped: ``skipped`` says why, the keys are
there with no values.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from typing import Any, Callable, Iterator

import numpy as np

from .common import TS, BenchConfig, median, no_gc, p95, quiet_c_stdout, to_ms

__all__ = ["bench_peers", "peers_available", "casadi_f", "casadi_F", "DoMPCPeer",
           "CasadiQPPeer", "CONTROLLERS", "SKIP_REASON", "PREDICTION_STEPS", "LIMITS"]

#: the controllers of the interleaved loop, in stepping order
CONTROLLERS = ("mpc-rnn", "mpc-rnn-nplpt", "nmpc-lm", "nmpc-sqp", "do-mpc",
               "casadi-qp-qrqp", "casadi-qp-osqp")
#: why the family is skipped without the extra (bench.json's ``peers.skipped``)
SKIP_REASON = "do-mpc/casadi not installed: pip install -e '.[peers]'"
#: samples of the open-loop prediction check
PREDICTION_STEPS = 40
#: the checks' limits (relative)
LIMITS = {"prediction": 1e-9, "optimum": 1e-6, "qp_H_f": 1e-9, "qp_du": 1e-6}
#: samples of the probe that tells whether a colleague's option really runs
PROBE_STEPS = 3
#: the controller's expm: 2^-SQUARINGS scaling, Taylor degree TAYLOR_DEGREE
SQUARINGS, TAYLOR_DEGREE = 3, 10


def _import_peers():
    """(casadi, do_mpc); do-mpc's import warnings about its optional features (ONNX,
    OPC UA, PyTorch: its "full" extra) are silenced. ImportError if either is missing."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import casadi
        import do_mpc
    return casadi, do_mpc


@contextlib.contextmanager
def _quiet_dompc() -> Iterator[None]:
    """Silence casadi 3.8's FutureWarning about numpy functions called on casadi
    values, which do-mpc 5.1.2's own set-up code triggers (np.any on a DM in
    ``MPC._check_validity``): nothing of ours, and nothing to act on here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=FutureWarning,
                                message=r"(?s).*numpy function was called on a casadi")
        yield


def peers_available() -> tuple[bool, str | None]:
    """(True, None) if do-mpc and casadi import, else (False, why)."""
    try:
        _import_peers()
    except ImportError as exc:
        return False, f"{SKIP_REASON} ({exc})"
    return True, None


# ----------------------------------------------------------------------------------
# The model in CasADi
# ----------------------------------------------------------------------------------

def casadi_f(params, x, tau):
    """x_dot = f(x, tau) of SPEC §1 as a CasADi expression (no drift, gamma = 1):
    ``eta_dot = J(psi) nu``, ``nu_dot = M^-1 (tau - C(nu) nu - D(nu) nu)`` with
    ``C(nu) = [[0, 0, -a], [0, 0, m11 u], [a, -m11 u, 0]]``, ``a = m22 v + m23 r`` and
    ``D(nu) = D_lin + diag(D_quad |nu|)``, as :func:`auvftc.model.dynamics.f`."""
    import casadi as ca
    psi, u, v, r = x[2], x[3], x[4], x[5]
    c, s = ca.cos(psi), ca.sin(psi)
    M, Dl, Dq = params.M, params.D_lin, params.D_quad
    m11, m22, m23 = float(M[0, 0]), float(M[1, 1]), float(M[1, 2])
    nu = ca.vertcat(u, v, r)
    a = m22 * v + m23 * r
    C = ca.vertcat(ca.horzcat(0, 0, -a), ca.horzcat(0, 0, m11 * u),
                   ca.horzcat(a, -m11 * u, 0))
    D = ca.DM(Dl) + ca.diag(ca.DM(Dq) * ca.fabs(nu))
    nu_dot = ca.mtimes(ca.DM(params.M_inv), tau - ca.mtimes(C, nu) - ca.mtimes(D, nu))
    return ca.vertcat(c * u - s * v, s * u + c * v, r, nu_dot)


def casadi_F(params, Ts: float):
    """The discrete model F of SPEC §3 (one classical RK4 step over Ts, tau held) as a
    CasADi Function ``F(x, tau) -> x_next``."""
    import casadi as ca
    x, tau = ca.SX.sym("x", 6), ca.SX.sym("tau", 3)
    return ca.Function("F", [x, tau], [_rk4(params, x, tau, Ts)], ["x", "tau"], ["x_next"])


def _rk4(params, x, tau, h: float):
    k1 = casadi_f(params, x, tau)
    k2 = casadi_f(params, x + 0.5 * h * k1, tau)
    k3 = casadi_f(params, x + 0.5 * h * k2, tau)
    k4 = casadi_f(params, x + h * k3, tau)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _expm(Z, n: int):
    """exp(Z) (n x n, CasADi SX): scaling by 2^-SQUARINGS, a degree-TAYLOR_DEGREE Taylor
    polynomial in Horner form, SQUARINGS squarings (as dynamics.expm_small, with the
    scaling fixed: ||Z||_1 is about 0.5 at Ts = 0.2 s, so the truncation is < 1e-18)."""
    import casadi as ca
    X = Z * (0.5 ** SQUARINGS)
    eye = ca.SX.eye(n)
    E = eye + X * (1.0 / TAYLOR_DEGREE)
    for k in range(TAYLOR_DEGREE - 1, 0, -1):
        E = eye + ca.mtimes(X, E) * (1.0 / k)
    for _ in range(SQUARINGS):
        E = ca.mtimes(E, E)
    return E


# ----------------------------------------------------------------------------------
# The peers
# ----------------------------------------------------------------------------------

def _stage_cost(ca, x, r: np.ndarray, Q: np.ndarray):
    e = ca.DM(r) - x
    return ca.mtimes([e.T, ca.DM(Q), e])


class DoMPCPeer:
    """do-mpc's MPC on the E3.1 problem (see the module docstring): ``step(x, t)``
    returns u(k) (3,); ``u_prev`` is do-mpc's own."""

    def __init__(self, params, settings, x0, quiet: bool = True):
        ca, do_mpc = _import_peers()
        s = settings
        self.N, self.Nu, self.Ts = s.N, s.Nu, s.Ts
        self.params = params
        r = s.reference.preview(np.array([0.0]))[0]   # setpoint (E3.1): constant
        self.r = r
        self.Q = np.array(s.Q, dtype=float)
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(6, 1))
        tau = model.set_variable("_u", "tau", shape=(3, 1))
        model.set_rhs("x", _rk4(params, x, tau, s.Ts))
        model.setup()
        self.model = model
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = s.N
        mpc.settings.t_step = s.Ts
        mpc.settings.store_full_solution = False
        if quiet:
            mpc.settings.supress_ipopt_output()
        l_x = _stage_cost(ca, x, r, self.Q)
        mpc.set_objective(lterm=l_x, mterm=l_x)
        du = tau - mpc.u_prev["tau"]
        mpc.set_rterm(rterm=ca.mtimes([du.T, ca.DM(np.array(s.R, dtype=float)), du]))
        mpc.bounds["lower", "_u", "tau"] = np.array(params.tau_min, dtype=float)
        mpc.bounds["upper", "_u", "tau"] = np.array(params.tau_max, dtype=float)
        mpc.prepare_nlp()
        # move blocking: u_k = u_{k-1} for k >= Nu (the NMPC's input held after Nu)
        for k in range(s.Nu, s.N):
            c = mpc.opt_x["_u", k, 0] - mpc.opt_x["_u", k - 1, 0]
            mpc.nlp_cons.append(c)
            mpc.nlp_cons_lb.append(np.zeros(c.shape))
            mpc.nlp_cons_ub.append(np.zeros(c.shape))
        mpc.create_nlp()
        mpc.x0 = np.asarray(x0, dtype=float).reshape(6, 1)
        mpc.u0 = np.asarray(s.u0, dtype=float).reshape(3, 1)
        mpc.set_initial_guess()
        self.mpc = mpc
        nlp = mpc.nlp
        self._objective = ca.Function("J", [nlp["x"], nlp["p"]], [nlp["f"]])
        self._l0 = ca.Function("l0", [x], [l_x])
        self.successes = 0
        self.failures = 0

    def step(self, x: np.ndarray, t: float) -> np.ndarray:
        u = self.mpc.make_step(x.reshape(6, 1))
        if self.mpc.solver_stats.get("success", False):
            self.successes += 1
        else:
            self.failures += 1
        return u.ravel()

    # -- read-outs of the last solve (untimed) ---------------------------------------
    def objective(self) -> float:
        """do-mpc's objective at its last solution, the constant x_0 stage cost removed:
        eq. 3.2 of the solution."""
        mpc = self.mpc
        x0 = np.asarray(mpc.opt_p_num["_x0"]).ravel()
        J = float(self._objective(mpc.opt_x_num, mpc.opt_p_num))
        return J - float(self._l0(x0))

    def plan(self) -> np.ndarray:
        """The last solution's input blocks (Nu, 3)."""
        return np.array([np.asarray(self.mpc.opt_x_num["_u", j, 0]).ravel()
                         for j in range(self.Nu)])

    def planned_states(self) -> np.ndarray:
        """The last solution's states x_1..x_N (N, 6)."""
        return np.array([np.asarray(self.mpc.opt_x_num["_x", k, 0, -1]).ravel()
                         for k in range(1, self.N + 1)])


class CasadiQPPeer:
    """MPC-NPL's linearised QP built by one CasADi Function and solved by
    ``casadi.conic`` (plugin "qrqp" or "osqp"): ``step(x, t)`` returns u(k) (3,)."""

    def __init__(self, params, settings, plugin: str):
        import casadi as ca
        from ..controllers.mpc import align_heading
        self._ca, self._align = ca, align_heading
        s = settings
        N, Nu, Ts = s.N, s.Nu, s.Ts
        nd = 3 * Nu
        self.N, self.Nu, self.nd, self.Ts = N, Nu, nd, Ts
        self.plugin = plugin
        self.function = self._qp_function(params, s)
        self.Itil = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(3))
        self._A = ca.DM(self.Itil)
        opts: dict[str, Any] = {"error_on_fail": False}
        if plugin == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "print_info": False})
        elif plugin == "osqp":
            opts["osqp"] = {"verbose": False}
        self.solver = ca.conic(f"mpcnpl_{plugin}", plugin,
                               {"h": ca.Sparsity.dense(nd, nd), "a": self._A.sparsity()}, opts)
        self.reference = s.reference
        self._lead = Ts * np.arange(1, N + 1)
        self.u_min = np.array(params.tau_min, dtype=float)
        self.u_max = np.array(params.tau_max, dtype=float)
        self.u_prev = np.array(s.u0, dtype=float)
        self._x0 = np.zeros(nd)
        self._lam0 = np.zeros(nd)
        self.last: dict[str, Any] = {}
        self.failures = 0

    @staticmethod
    def _qp_function(params, s):
        """(x_hat, u_prev, r_bar (6N,)) -> (H, f, lower, upper) of SPEC §4 steps 1-5."""
        import casadi as ca
        N, Nu, Ts = s.N, s.Nu, s.Ts
        x, up = ca.SX.sym("x_hat", 6), ca.SX.sym("u_prev", 3)
        rbar = ca.SX.sym("r_bar", 6 * N)
        # step 1: free trajectory, u(k-1) held
        rows, xk = [], x
        for _ in range(N):
            xk = _rk4(params, xk, up, Ts)
            rows.append(xk)
        y0 = ca.vertcat(*rows)
        # step 2: linearisation at (x_hat, u(k-1)), zero-order hold
        fx = casadi_f(params, x, up)
        A, B = ca.jacobian(fx, x), ca.jacobian(fx, up)
        Z = ca.vertcat(ca.horzcat(A * Ts, B * Ts), ca.SX.zeros(3, 9))
        E = _expm(Z, 9)
        Ad, Bd = E[:6, :6], E[:6, 6:]
        # step 3: step response S_j = sum_{l<j} Ad^l Bd, G block (i, w) = S_{i-w+1}
        S, P, acc = [], Bd, ca.SX.zeros(6, 3)
        for _ in range(N):
            acc = acc + P
            S.append(acc)
            P = ca.mtimes(Ad, P)
        cols = []
        for w in range(Nu):
            cols.append(ca.vertcat(ca.SX.zeros(6 * w, 3), *S[:N - w]))
        G = ca.horzcat(*cols)
        # step 4: H, f
        Qbar = ca.DM(np.kron(np.eye(N), np.array(s.Q, dtype=float)))
        Rbar = ca.DM(np.kron(np.eye(Nu), np.array(s.R, dtype=float)))
        QG = ca.mtimes(Qbar, G)
        H = 2.0 * (ca.mtimes(G.T, QG) + Rbar)
        f = -2.0 * ca.mtimes(QG.T, rbar - y0)
        # step 5: input limits as increments
        lower = ca.repmat(ca.DM(params.tau_min), Nu, 1) - ca.repmat(up, Nu, 1)
        upper = ca.repmat(ca.DM(params.tau_max), Nu, 1) - ca.repmat(up, Nu, 1)
        return ca.Function("mpcnpl_qp", [x, up, rbar], [H, f, lower, upper],
                           ["x_hat", "u_prev", "r_bar"], ["H", "f", "lower", "upper"])

    def r_bar(self, x: np.ndarray, t: float) -> np.ndarray:
        r = self.reference.preview(t + self._lead)
        self._align(r, float(x[2]))
        return r.ravel()

    def step(self, x: np.ndarray, t: float) -> np.ndarray:
        rb = self.r_bar(x, t)
        H, f, lo, hi = self.function(x, self.u_prev, rb)
        sol = self.solver(h=H, g=f, a=self._A, lba=lo, uba=hi, x0=self._x0,
                          lam_a0=self._lam0)
        if not self.solver.stats().get("success", False):
            self.failures += 1
        du = np.asarray(sol["x"]).ravel()
        lam = np.asarray(sol["lam_a"]).ravel()
        u = self.u_prev + du[:3]
        # warm start: plan and row multipliers shifted by one sample
        self._x0 = np.concatenate((du[3:], np.zeros(3)))
        self._lam0 = np.concatenate((lam[3:], lam[-3:]))
        self.last = {"du": du, "u_prev": self.u_prev, "x": x, "t": t}
        self.u_prev = u
        return u


# ----------------------------------------------------------------------------------
# Our controllers behind the same step(x, t)
# ----------------------------------------------------------------------------------

class _Ours:
    """One of our controllers: ``step(x, t)`` is ``Controller.step(x, ones, t)``."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self._ones = np.ones(3)
        self.failures = 0
        self.last_out = None

    def step(self, x: np.ndarray, t: float) -> np.ndarray:
        out = self.ctrl.step(x, self._ones, t)
        if out.fallback:
            self.failures += 1
        self.last_out = out
        return out.tau_cmd


def _settings(kind: str, N: int, Nu: int, **extra):
    from ..controllers import MPCSettings, NMPCSettings
    cls = MPCSettings if kind == "mpc" else NMPCSettings
    return cls.preset("E3.1", N=N, Nu=Nu, **extra)


def _make_ours(name: str, params, N: int, Nu: int):
    from ..controllers import MPCNPL, NMPC
    if name == "mpc-rnn":
        return MPCNPL(params, _settings("mpc", N, Nu, qp_backend="rnn", kernel="fast"))
    if name == "mpc-rnn-nplpt":
        return MPCNPL(params, _settings("mpc", N, Nu, qp_backend="rnn", kernel="fast",
                                        linearisation="trajectory_repeated"))
    if name == "nmpc-lm":
        return NMPC(params, _settings("nmpc", N, Nu, solver="lm"))
    if name == "nmpc-sqp":
        return NMPC(params, _settings("nmpc", N, Nu, solver="sqp"))
    raise KeyError(name)


#: the colleagues' options: variant -> (base controller, what the option is)
VARIANTS = {"mpc-rnn-nplpt": ("mpc-rnn", "linearisation = 'trajectory_repeated'"),
            "nmpc-sqp": ("nmpc-lm", "solver = 'sqp'")}


def _why(exc: BaseException) -> str:
    return f"unavailable: {type(exc).__name__}: {exc}".replace("\n", " ")[:300]


def _probe(name: str, params, N: int, Nu: int, x0: np.ndarray) -> str | None:
    """None if the variant ``name`` runs, else "unavailable: <why>": its settings or
    its construction raise, a probe step raises or falls back, or the option is
    accepted but the probe runs bit for bit as the base controller (the option is not
    implemented yet)."""
    from ..model import dynamics
    base_name, option = VARIANTS[name]
    try:
        variant = _make_ours(name, params, N, Nu)
    except Exception as exc:     # noqa: BLE001 (a colleague's work in progress)
        return _why(exc)
    base = _make_ours(base_name, params, N, Nu)
    ones = np.ones(3)
    xb, xv = x0.copy(), x0.copy()
    same = True
    for k in range(PROBE_STEPS):
        ob = base.step(xb, ones, TS * k)
        try:
            ov = variant.step(xv, ones, TS * k)
        except Exception as exc:  # noqa: BLE001
            return _why(exc)
        if ov.fallback:
            return f"unavailable: {ov.status} at probe sample {k}"
        same = same and bool(np.array_equal(ob.tau_cmd, ov.tau_cmd))
        xb = dynamics.F(params, xb, ob.tau_cmd, TS)
        xv = dynamics.F(params, xv, ov.tau_cmd, TS)
    if same:
        return (f"unavailable: {option} is accepted but runs bit for bit as {base_name} "
                f"over {PROBE_STEPS} samples (not implemented yet)")
    return None


# ----------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------

def _rel(a: np.ndarray, b: np.ndarray, floor: float = 0.0) -> float:
    """max |a - b| / max(floor, max |b|)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(floor, float(np.max(np.abs(b))) if b.size else 0.0)
    return float(np.max(np.abs(a - b))) / scale if scale > 0 else float(np.max(np.abs(a - b)))


def check_prediction(params, x0: np.ndarray, steps: int = PREDICTION_STEPS) -> dict:
    """do-mpc's simulator of the discrete model against simulate_inputs (one RK4 step
    per sample) under a varied input sequence within the limits."""
    from ..model import dynamics
    _, do_mpc = _import_peers()
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", shape=(6, 1))
    tau = model.set_variable("_u", "tau", shape=(3, 1))
    model.set_rhs("x", _rk4(params, x, tau, TS))
    model.setup()
    sim = do_mpc.simulator.Simulator(model)
    sim.set_param(t_step=TS)
    sim.setup()
    sim.x0 = np.asarray(x0, dtype=float).reshape(6, 1)
    hi = np.array(params.tau_max, dtype=float)
    k = np.arange(steps)[:, None]
    taus = 0.6 * hi * np.sin(0.3 * k + np.arange(3)[None, :])
    ours = dynamics.simulate_inputs(params, x0, taus, TS)
    theirs = np.array([np.asarray(sim.make_step(u.reshape(3, 1))).ravel() for u in taus])
    diff = float(np.max(np.abs(theirs - ours)))
    rel = diff / max(1.0, float(np.max(np.abs(ours))))
    return {"what": f"do-mpc Simulator of the discrete model vs dynamics.simulate_inputs, "
                    f"{steps} samples of a varied input (0.6 tau_max sin)",
            "steps": steps, "max_abs_diff": diff, "max_rel_diff": rel,
            "limit": LIMITS["prediction"], "ok": bool(rel <= LIMITS["prediction"])}


def _our_cost(nmpc, x: np.ndarray, t: float, U: np.ndarray, u_prev: np.ndarray) -> float:
    """Eq. 3.2 of the plan U (Nu blocks, held after) by our NMPC's residual."""
    from ..controllers.mpc import align_heading
    r_bar = nmpc.reference_preview(t + nmpc.Ts * np.arange(1, nmpc.N + 1))
    align_heading(r_bar, float(x[2]))
    res = nmpc.residual(x, np.ones(3), r_bar, np.asarray(U, dtype=float).ravel(), u_prev)
    return float(res @ res)


def _optimum_check(case: tuple[int, int], dompc: DoMPCPeer, nmpc_entry, nmpc_name: str,
                   params, x0: np.ndarray, u_prev: np.ndarray) -> dict:
    """The first sample's optima (both solves cold at x0, u(-1) = u0)."""
    from ..model import dynamics
    N, Nu = case
    nmpc = nmpc_entry.ctrl
    info = nmpc.last_info
    d_cost = dompc.objective()
    d_plan = dompc.plan()
    d_ours = _our_cost(nmpc, x0, 0.0, d_plan, u_prev)
    U = info.get("U")
    if U is not None:
        n_cost = _our_cost(nmpc, x0, 0.0, U, u_prev)
    else:
        n_cost = info.get("cost")
    blocked = d_plan[np.minimum(np.arange(N), Nu - 1)]
    states = dynamics.simulate_inputs(params, x0, blocked, TS)
    gap = float(np.max(np.abs(dompc.planned_states() - states)))
    out = {"N": N, "Nu": Nu, "nmpc_solver": nmpc_name.split("-")[1],
           "dompc_cost": d_cost, "nmpc_cost": n_cost,
           "our_cost_of_dompc_plan": d_ours,
           "cost_function_rel_diff": abs(d_cost - d_ours) / max(abs(d_ours), 1e-300),
           "dompc_plan_state_gap": gap, "limit": LIMITS["optimum"]}
    if n_cost is None:
        out.update(rel_diff=None, ok=False, note="the NMPC reported no plan or cost")
    else:
        rel = abs(d_cost - float(n_cost)) / max(abs(d_cost), abs(float(n_cost)), 1e-300)
        out.update(rel_diff=rel, ok=bool(rel <= LIMITS["optimum"]))
    return out


class _QPCheck:
    """CasADi's QPs against ours at every sample of their closed loops (untimed): H, f
    and qrqp's du are checked; osqp's du deviation is recorded."""

    def __init__(self, params, N: int, Nu: int):
        from ..controllers import MPCNPL
        from ..controllers.mpc import make_qp_solver
        self.ref = MPCNPL(params, _settings("mpc", N, Nu, qp_backend="daqp",
                                            kernel="reference"))
        self.daqp = make_qp_solver("daqp", {})
        self.rnn = make_qp_solver("rnn", {}, "fast")
        self.H = self.f = self.du_daqp = self.du_rnn = self.obj = 0.0
        self.osqp: float | None = None
        self.samples = 0
        self.unsolved = 0

    def _ours(self, peer: CasadiQPPeer):
        """Our MPCProblem at the peer's last (x_hat, u(k-1), t), and the peer's H, f."""
        last = peer.last
        x, u_prev, t = last["x"], last["u_prev"], last["t"]
        prob = self.ref.build_problem(x, np.ones(3), t, u_prev)
        H, f, _, _ = peer.function(x, u_prev, peer.r_bar(x, t))
        return prob, np.asarray(H), np.asarray(f).ravel()

    def _solve(self, solver, prob):
        from ..qp import QP
        res = solver.solve(QP(prob.H, prob.f, prob.E, prob.lower, prob.upper))
        if res.status != "solved":
            self.unsolved += 1
            return None
        return np.asarray(res.x)

    def add(self, peer: CasadiQPPeer) -> None:
        """A sample of the qrqp loop: everything is checked."""
        prob, H, f = self._ours(peer)
        du = peer.last["du"]
        self.H = max(self.H, _rel(H, prob.H))
        self.f = max(self.f, _rel(f, prob.f))
        x_daqp, x_rnn = self._solve(self.daqp, prob), self._solve(self.rnn, prob)
        if x_daqp is not None:
            self.du_daqp = max(self.du_daqp, _rel(du, x_daqp, floor=1.0))

            def J(v):
                return 0.5 * float(v @ prob.H @ v) + float(prob.f @ v)
            self.obj = max(self.obj, abs(J(du) - J(x_daqp)) / max(1.0, abs(J(x_daqp))))
        if x_rnn is not None:
            self.du_rnn = max(self.du_rnn, _rel(du, x_rnn, floor=1.0))
        self.samples += 1

    def add_osqp(self, peer: CasadiQPPeer) -> None:
        """A sample of the osqp loop: its du against DAQP's on our QP (recorded)."""
        prob, _, _ = self._ours(peer)
        x_daqp = self._solve(self.daqp, prob)
        if x_daqp is not None:
            self.osqp = max(self.osqp or 0.0, _rel(peer.last["du"], x_daqp, floor=1.0))

    def result(self, N: int, Nu: int) -> dict:
        ok = (self.H <= LIMITS["qp_H_f"] and self.f <= LIMITS["qp_H_f"]
              and self.du_daqp <= LIMITS["qp_du"] and self.du_rnn <= LIMITS["qp_du"]
              and self.unsolved == 0 and self.samples > 0)
        return {"N": N, "Nu": Nu, "samples": self.samples,
                "H_max_rel_diff": self.H, "f_max_rel_diff": self.f,
                "du_max_rel_diff_daqp": self.du_daqp, "du_max_rel_diff_rnn": self.du_rnn,
                "objective_max_rel_diff_daqp": self.obj, "unsolved": self.unsolved,
                "osqp_du_max_rel_diff_daqp": self.osqp,
                "limit_H_f": LIMITS["qp_H_f"], "limit_du": LIMITS["qp_du"], "ok": bool(ok)}


# ----------------------------------------------------------------------------------
# The interleaved closed loop
# ----------------------------------------------------------------------------------

def _case(params, N: int, Nu: int, steps: int, plugins: tuple[str, ...],
          log: Callable[[str], None]) -> dict:
    """One (N, Nu): build every controller, probe the colleagues' options, run the
    interleaved loop with the checks; returns rows, trajectories, checks."""
    from ..model import dynamics
    from ..model.plant import X0_THESIS
    x0 = np.array(X0_THESIS, dtype=float)
    status: dict[str, str] = {}
    entries: dict[str, Any] = {}
    for name in CONTROLLERS:
        if name in VARIANTS:
            why = _probe(name, params, N, Nu, x0)
            if why is not None:
                status[name] = why
                continue
        if name.startswith(("mpc", "nmpc")):
            entries[name] = _Ours(_make_ours(name, params, N, Nu))
        elif name == "do-mpc":
            with quiet_c_stdout(), _quiet_dompc():
                entries[name] = DoMPCPeer(params, _settings("nmpc", N, Nu), x0)
        else:
            plugin = name.rsplit("-", 1)[1]
            if plugin not in plugins:
                status[name] = f"unavailable: casadi has no conic plugin '{plugin}'"
                continue
            entries[name] = CasadiQPPeer(params, _settings("mpc", N, Nu), plugin)
    u0 = np.array(_settings("mpc", N, Nu).u0, dtype=float)
    lo, hi = np.array(params.tau_min, dtype=float), np.array(params.tau_max, dtype=float)
    state = {n: x0.copy() for n in entries}
    traj = {n: [x0.copy()] for n in entries}
    cpu = {n: [] for n in entries}
    wall = {n: [] for n in entries}
    viol = {n: 0.0 for n in entries}
    qp_check = _QPCheck(params, N, Nu) if "casadi-qp-qrqp" in entries else None
    optimum = None
    pc, pt = time.perf_counter, time.process_time
    with quiet_c_stdout(), no_gc():
        for k in range(steps):
            t = TS * k
            for name in list(entries):
                entry, x = entries[name], state[name]
                try:
                    c0, w0 = pt(), pc()
                    u = entry.step(x, t)
                    w1, c1 = pc(), pt()
                except Exception as exc:  # noqa: BLE001 (a colleague's work in progress)
                    if name not in VARIANTS:
                        raise
                    status[name] = _why(exc) + f" (at sample {k})"
                    del entries[name]
                    continue
                cpu[name].append(c1 - c0)
                wall[name].append(w1 - w0)
                u = np.asarray(u, dtype=float).ravel()
                viol[name] = max(viol[name], float(np.max(np.maximum(u - hi, lo - u))), 0.0)
                state[name] = dynamics.F(params, x, u, TS)
                traj[name].append(state[name].copy())
                # untimed: the checks
                if name == "casadi-qp-qrqp":
                    qp_check.add(entry)
                elif name == "casadi-qp-osqp" and qp_check is not None:
                    qp_check.add_osqp(entry)
            if k == 0 and "do-mpc" in entries:
                nmpc_name = "nmpc-sqp" if "nmpc-sqp" in entries else "nmpc-lm"
                optimum = _optimum_check((N, Nu), entries["do-mpc"], entries[nmpc_name],
                                         nmpc_name, params, x0, u0)
    rows = []
    for name in CONTROLLERS:
        row: dict[str, Any] = {"controller": name, "N": N, "Nu": Nu}
        if name in entries and cpu[name]:
            c, w = to_ms(cpu[name]), to_ms(wall[name])
            row.update(cpu_ms_median=median(c), cpu_ms_p95=p95(c), wall_ms_median=median(w),
                       wall_ms_p95=p95(w), status="ok", steps=len(c),
                       failures=int(entries[name].failures),
                       max_input_violation=viol[name])
        else:
            row.update(cpu_ms_median=None, cpu_ms_p95=None, wall_ms_median=None,
                       wall_ms_p95=None, status=status.get(name, "unavailable"), steps=0,
                       failures=0, max_input_violation=None)
        rows.append(row)
        if row["status"] == "ok":
            log(f"peers N={N} Nu={Nu} {name}: CPU median {row['cpu_ms_median']:.3g} ms, "
                f"wall {row['wall_ms_median']:.3g} ms")
        else:
            log(f"peers N={N} Nu={Nu} {name}: {row['status']}")
    return {"rows": rows, "traj": {n: np.array(v) for n, v in traj.items() if n in entries},
            "optimum": optimum,
            "qp": qp_check.result(N, Nu) if qp_check is not None else None,
            "violation": viol}


def _ratio(rows: list[dict], num: str, den: str) -> float | None:
    a = next((r for r in rows if r["controller"] == num), None)
    b = next((r for r in rows if r["controller"] == den), None)
    if not a or not b or a["cpu_ms_median"] is None or not b["cpu_ms_median"]:
        return None
    return a["cpu_ms_median"] / b["cpu_ms_median"]


def _distance(traj: dict, a: str, b: str) -> float | None:
    if a not in traj or b not in traj:
        return None
    n = min(len(traj[a]), len(traj[b]))
    d = traj[a][:n, :2] - traj[b][:n, :2]
    return float(np.max(np.hypot(d[:, 0], d[:, 1])))


def _max(values) -> float | None:
    v = [x for x in values if x is not None]
    return max(v) if v else None


def empty_doc(reason: str | None = None) -> dict:
    """The family's keys with no values (``skipped`` says why)."""
    return {"skipped": reason, "failed": None, "rows": [], "checks": {},
            "ratio_nmpc_dompc": None, "ratio_nmpc_dompc_cases": {},
            "ratio_mpcrnn_casadi_qp": None, "ratio_mpcrnn_casadi_qp_cases": {},
            "trajectory_diff_m": None, "trajectory_diff_m_cases": {},
            "ratio_nmpc_lm_dompc": None, "ratio_nmpc_lm_dompc_cases": {},
            "trajectory_diff_m_lm": None, "trajectory_diff_m_mpcrnn_casadi_qp": None,
            "max_input_violation": None}


def bench_peers(cfg: BenchConfig, log: Callable[[str], None]) -> dict:
    """The peers family (the module docstring). Never raises for a missing extra: the
    document says ``skipped``; a violated formulation check is ``failed`` (logged)."""
    ok, why = peers_available()
    if not ok:
        log(f"peers: skipped, {SKIP_REASON}")
        return empty_doc(why)
    ca, do_mpc = _import_peers()
    from ..model.plant import X0_THESIS
    from ..model.vehicle import load_vehicle
    params = load_vehicle()
    plugins = tuple(p for p in ("qrqp", "osqp") if ca.has_conic(p))
    x0 = np.array(X0_THESIS, dtype=float)
    doc = empty_doc()
    t_start = time.perf_counter()
    checks: dict[str, Any] = {"limits": dict(LIMITS)}
    with quiet_c_stdout(), _quiet_dompc():
        checks["prediction"] = check_prediction(params, x0)
    log(f"peers: prediction check, max rel diff {checks['prediction']['max_rel_diff']:.2g}")
    optimum, qp, rows = [], [], []
    cases: dict[str, dict] = {}
    for N, Nu in cfg.peers_cases():
        res = _case(params, N, Nu, cfg.peers_steps, plugins, log)
        rows += res["rows"]
        key = f"N={N},Nu={Nu}"
        cases[key] = {
            "nmpc_dompc": _ratio(res["rows"], "nmpc-sqp", "do-mpc"),
            "nmpc_lm_dompc": _ratio(res["rows"], "nmpc-lm", "do-mpc"),
            "mpcrnn_casadi": _ratio(res["rows"], "mpc-rnn", "casadi-qp-qrqp"),
            "traj": _distance(res["traj"], "nmpc-sqp", "do-mpc"),
            "traj_lm": _distance(res["traj"], "nmpc-lm", "do-mpc"),
            "traj_qp": _distance(res["traj"], "mpc-rnn", "casadi-qp-qrqp"),
        }
        if res["optimum"] is not None:
            optimum.append(res["optimum"])
        if res["qp"] is not None:
            qp.append(res["qp"])
    checks["optimum"] = optimum
    checks["qp"] = qp
    failed = [f"prediction {checks['prediction']['max_rel_diff']:.3g} > "
              f"{LIMITS['prediction']:g}"] if not checks["prediction"]["ok"] else []
    failed += [f"optimum N={c['N']} Nu={c['Nu']} rel diff {c['rel_diff']} > "
               f"{LIMITS['optimum']:g}" for c in optimum if not c["ok"]]
    failed += [f"qp N={c['N']} Nu={c['Nu']} (H {c['H_max_rel_diff']:.3g}, f "
               f"{c['f_max_rel_diff']:.3g}, du daqp {c['du_max_rel_diff_daqp']:.3g}, du rnn "
               f"{c['du_max_rel_diff_rnn']:.3g}, unsolved {c['unsolved']})"
               for c in qp if not c["ok"]]
    if not optimum:
        failed.append("optimum: do-mpc did not run")
    if not qp:
        failed.append("qp: the CasADi qrqp controller did not run")
    checks["ok"] = not failed
    doc["failed"] = ("formulation checks violated: " + "; ".join(failed)) if failed else None
    if failed:
        log(f"peers: FAILED -- {doc['failed']}")
    viol = [r["max_input_violation"] for r in rows if r["max_input_violation"] is not None]

    def per_case(key):
        return {c: v[key] for c, v in cases.items()}
    doc.update(
        rows=rows, checks=checks,
        ratio_nmpc_dompc_cases=per_case("nmpc_dompc"),
        ratio_nmpc_dompc=_max(per_case("nmpc_dompc").values()),
        ratio_nmpc_lm_dompc_cases=per_case("nmpc_lm_dompc"),
        ratio_nmpc_lm_dompc=_max(per_case("nmpc_lm_dompc").values()),
        ratio_mpcrnn_casadi_qp_cases=per_case("mpcrnn_casadi"),
        ratio_mpcrnn_casadi_qp=_max(per_case("mpcrnn_casadi").values()),
        trajectory_diff_m_cases=per_case("traj"),
        trajectory_diff_m=_max(per_case("traj").values()),
        trajectory_diff_m_lm_cases=per_case("traj_lm"),
        trajectory_diff_m_lm=_max(per_case("traj_lm").values()),
        trajectory_diff_m_mpcrnn_casadi_qp=_max(per_case("traj_qp").values()),
        max_input_violation=max(viol) if viol else None,
        steps=int(cfg.peers_steps), cases=[list(c) for c in cfg.peers_cases()],
        conic_plugins=list(plugins),
        versions={"casadi": ca.__version__, "do_mpc": do_mpc.__version__},
        settings=SETTINGS_NOTES, total_s=time.perf_counter() - t_start)
    return doc


#: the settings in words (``peers.settings``)
SETTINGS_NOTES = {
    "problem": "E3.1: Ts = 0.2 s, setpoint [2.4, 2, pi/4], Q = 1e4 I6, R = I3, "
               "u(-1) = (4, 4, 0), x0 = [0, 0, pi/15, 0, 0, 0], models/thesis_code, "
               "input limits of the vehicle; plant = F (one RK4 step), no noise, gamma = 1",
    "do-mpc": "discrete model x_next = RK4(f) (SX), lterm = mterm = (r - x)'Q(r - x), "
              "rterm (u_k - u_{k-1})'R(u_k - u_{k-1}), input bounds, move blocking "
              "u_k = u_{k-1} for k >= Nu as NLP equality constraints (prepare_nlp / "
              "nlp_cons / create_nlp); IPOPT (MUMPS) with supress_ipopt_output, default "
              "tolerances and do-mpc's warm start; store_full_solution false, other "
              "do-mpc settings default",
    "casadi-qp": "MPC-NPL's QP (free trajectory, ZOH linearisation by a Taylor expm, "
                 "step-response G, H, f, input bounds as increments) as one SX Function; "
                 "casadi.conic qrqp / osqp at default settings, warm start shifted; "
                 "applied u = u(k-1) + du(k|k) (not saturated)",
    "ours": "mpc-rnn: MPCNPL E3.1 preset, qp_backend rnn, kernel fast; mpc-rnn-nplpt: "
            "the same with linearisation trajectory_repeated; nmpc-lm / nmpc-sqp: NMPC "
            "E3.1 preset, solver lm / sqp",
    "timing": "one interleaved closed loop per (N, Nu), each controller its own state, "
              "each step timed whole: time.process_time (CPU) and time.perf_counter "
              "(wall); gc off",
}
