"""The dual EKF's drift hypothesis (``drift_select``; docs/observers.md "Drift
hypothesis"): the drift-aware filter weighed against the same filter without the drift
states by the windowed log-likelihood ratio of their innovations.

Open loop with the persistently exciting multisine of auvftc.observers.accuracy, G5 from
10 s (inside the initial fast phase of change-triggered forgetting, 0-20 s)."""

import dataclasses

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.fmi.host import OK, FMUInstance
from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKF, DualEKFSettings
from auvftc.observers.accuracy import FAULT_SETS, simulate
from observer_fmu import lockstep

P = load_vehicle()
TS = 0.2
SELECT = DualEKFSettings(drift_aware=True, drift_select=True, forgetting="change_triggered")
# the two hypotheses on their own, on the compiled path as inside the selection
AWARE = dataclasses.replace(SELECT, drift_select=False)
FREE = dataclasses.replace(AWARE, drift_aware=False)


def data_for(drift, steps=600, seed=1):
    return simulate(P, steps, gamma=FAULT_SETS["G5"], onset=10.0,
                    config=PlantConfig(seed=seed, drift_sigma=drift, drift_bound=50.0))


def run_all(data, settings=SELECT):
    """Per sample: the selecting filter's outputs, its ratio, and both hypotheses' own
    gamma_hat."""
    sel_obs, aware, free = DualEKF(P, settings), DualEKF(P, AWARE), DualEKF(P, FREE)
    rows = []
    for k in range(len(data.t)):
        u = data.u[k - 1] if k else data.u[0]
        out = sel_obs.step(data.y[k], u)
        assert out.ok, out.status
        rows.append((out, sel_obs.drift_llr, aware.step(data.y[k], u),
                     free.step(data.y[k], u)))
    return rows


def test_settings_defaults_and_validation():
    st = DualEKFSettings()
    assert (st.drift_select, st.drift_select_rho, st.drift_select_threshold,
            st.drift_select_min_s) == (False, 0.995, 5.0, 10.0)
    base = {"drift_aware": True, "forgetting": "change_triggered"}
    assert DualEKFSettings.from_dict({**base, "drift_select": True}).drift_select
    with pytest.raises(ConfigError, match="'dual_ekf.drift_select' = true needs "
                                          "'dual_ekf.drift_aware' = true"):
        DualEKFSettings.from_dict({"forgetting": "change_triggered", "drift_select": True})
    with pytest.raises(ConfigError, match="'dual_ekf.forgetting' = 'change_triggered'"):
        DualEKFSettings.from_dict({"drift_aware": True, "drift_select": True})
    with pytest.raises(ConfigError, match="sensor_fdi.enabled"):
        DualEKFSettings.from_dict({**base, "drift_select": True,
                                   "sensor_fdi": {"enabled": True}})
    for key, bad in [("drift_select_rho", 1.0), ("drift_select_rho", 0.0),
                     ("drift_select_threshold", -1.0), ("drift_select_min_s", -1.0),
                     ("drift_select", "yes")]:
        with pytest.raises(ConfigError, match=key):
            DualEKFSettings.from_dict({**base, key: bad})
    # both filters on the compiled path (tests/test_fast_observer_plant.py: = reference)
    obs = DualEKF(P, SELECT)
    assert obs.kernel == "fast" and obs.alt.kernel == "fast", obs.kernel_note
    assert not obs.alt.settings.drift_aware


def test_without_drift_selects_the_drift_free_filter():
    """No drift: the drift-aware filter's estimate until the ratio says otherwise, then
    exactly the drift-free filter's (measured switch 97.2 s, seed 1); that one is the
    better estimate here (final error 0.0014 against 0.0053 on gamma_2)."""
    data = data_for(0.0)
    rows = run_all(data)
    sel = np.array([r[0].drift_selected for r in rows])
    llr = np.array([r[1] for r in rows])
    t_switch = data.t[np.argmax(~sel)]
    assert sel[data.t < 20.0].all() and not sel[-50:].any()
    assert 30.0 <= t_switch <= 120.0, t_switch
    for out, _, aware, free in rows:
        ref = aware if out.drift_selected else free
        np.testing.assert_array_equal(out.gamma_hat, ref.gamma_hat)
        np.testing.assert_array_equal(out.Pw_diag, ref.Pw_diag)
        np.testing.assert_array_equal(out.x_hat, ref.x_hat)
        assert out.adapting == ref.adapting
    assert np.all(rows[-1][0].d_hat == 0.0)        # the drift-free filter has no drift
    assert llr[-1] < -SELECT.drift_select_threshold
    err = np.abs(rows[-1][0].gamma_hat - data.gamma[-1])
    err_aware = np.abs(rows[-1][2].gamma_hat - data.gamma[-1])
    assert err.max() <= 0.005 and err.max() < err_aware.max()


def test_under_drift_keeps_the_drift_aware_filter():
    """Drift sigma 1 N/sqrt(s): the drift-aware filter's estimate at every sample (the
    ratio grows to the thousands: measured 1487 at 120 s, seed 1)."""
    data = data_for(1.0)
    rows = run_all(data)
    assert all(r[0].drift_selected for r in rows)
    for out, _, aware, _ in rows:
        np.testing.assert_array_equal(out.gamma_hat, aware.gamma_hat)
        np.testing.assert_array_equal(out.d_hat, aware.d_hat)
    assert rows[-1][1] > 500.0


def test_ratio_held_during_the_drift_aware_fast_phases():
    """The ratio does not move while the drift-aware filter adapts (the initial fast
    phase, with the fault inside it, and the one its detection starts just after), and
    does at every other sample."""
    data = data_for(0.0, steps=400)
    sel_obs = DualEKF(P, SELECT)
    held, moved = [], []
    for k in range(len(data.t)):
        before = sel_obs.drift_llr
        sel_obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
        (held if sel_obs.adapting else moved).append(sel_obs.drift_llr - before)
    assert len(held) >= 199 and np.all(np.array(held) == 0.0)
    assert len(moved) >= 150 and np.count_nonzero(moved) == len(moved)


def test_a_drift_aware_detection_starts_a_fast_phase_in_both_filters():
    """G5 from 60 s (after the initial fast phase). With the drift-free filter's own
    test blinded (statistic 0), it still adapts from the drift-aware filter's detection
    sample on, with its P_gamma reset there; the other way round, the drift-free
    filter's detections leave the drift-aware filter alone."""
    data = simulate(P, 500, gamma=FAULT_SETS["G5"], onset=60.0,
                    config=PlantConfig(seed=3, drift_sigma=0.0, drift_bound=50.0))
    hold = 100                                                     # change_hold_s / Ts
    ref = dataclasses.replace(SELECT, kernel="reference")   # the Python test, patchable
    obs = DualEKF(P, ref)
    obs.alt._score_statistic = lambda Z, V: 0.0
    main, alt, alt_end, pw_jump = [], [], [], []
    for k in range(len(data.t)):
        before = np.diag(obs.alt.P_gamma).copy()
        obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
        main.append(obs.adapting)
        alt.append(obs.alt.adapting)
        alt_end.append(obs.alt.fast_end)
        pw_jump.append(np.diag(obs.alt.P_gamma) / before)
    main = np.array(main)
    k_det = int(np.flatnonzero(~main[:-1] & main[1:])[0]) + 1      # first detection
    assert 60.0 <= data.t[k_det] <= 65.0, data.t[k_det]
    np.testing.assert_array_equal(alt, main)
    assert alt_end[k_det] == k_det + hold
    # the reset: P_gamma grows there (measured x95..x1200), never before (lambda = 1)
    assert (pw_jump[k_det] > 50.0).all() and (pw_jump[k_det - 1] <= 1.0 + 1e-9).all()

    obs = DualEKF(P, ref)
    obs._score_statistic = lambda Z, V: 0.0              # the drift-aware test blinded
    alt = []
    for k in range(len(data.t)):
        obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
        assert obs.adapting == (k < hold), k                       # the initial phase only
        alt.append(obs.alt.adapting)
    assert any(alt[hold:])                                         # its own detection


def test_no_decision_within_min_s_of_a_fast_phase():
    """The decision rule on prescribed innovations (both filters' samples replaced): 5
    samples of a fast phase, then the drift-free filter's innovations far the likelier
    (ratio -4.5 per sample, past h = 5 at the second): the selection changes only at the
    50th sample without a fast phase (drift_select_min_s = 10 s), and with 0 s at once.
    The numpy path, whose samples can be replaced (the fast path, the C core, equals it:
    tests/test_standalone_dual_ekf.py)."""
    def run(min_s):
        obs = DualEKF(P, dataclasses.replace(SELECT, drift_select_min_s=min_s,
                                             kernel="reference"))
        k_of = {"k": 0}

        def sample(norm):
            def compute(y, u, first, aid=None):
                return {"innovation_norm": norm, "innovation_logdet": 0.0,
                        "adapting": k_of["k"] < 5}
            return compute
        obs._compute_filter = sample(3.0)               # l = -4.5
        obs.alt._compute_filter = sample(0.0)           # l = 0
        sel = []
        for k in range(80):
            k_of["k"] = k
            sel.append(obs.step(np.zeros(6), np.zeros(3)).drift_selected)
        return np.array(sel)

    sel = run(10.0)
    assert sel[:54].all() and not sel[54:].any()      # samples 5..53 are 49 of evidence
    sel0 = run(0.0)
    assert sel0[:6].all() and not sel0[6:].any()      # |L| > 5 at the second sample


def test_reset_restores_both_filters():
    data = data_for(0.0, steps=300)
    obs = DualEKF(P, SELECT)
    first = [obs.step(data.y[k], data.u[k - 1] if k else data.u[0]).gamma_hat
             for k in range(len(data.t))]
    obs.reset()
    assert obs.drift_llr == 0.0 and obs.drift_selected and obs.alt.k == 0
    again = [obs.step(data.y[k], data.u[k - 1] if k else data.u[0]).gamma_hat
             for k in range(len(data.t))]
    np.testing.assert_array_equal(np.array(first), np.array(again))


def test_a_non_finite_drift_free_sample_holds_both_filters():
    """A sample on which the drift-free filter fails is refused as a whole: both filters
    and the ratio keep their state, the status says why, the next sample runs. The numpy
    path, whose samples can be replaced (the C core's check of the same values:
    dual_ekf_core.c nonfinite_key)."""
    data = data_for(0.0, steps=40)
    obs = DualEKF(P, dataclasses.replace(SELECT, kernel="reference"))
    for k in range(30):
        obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
    before = (obs.gamma.copy(), obs.alt.gamma.copy(), obs.alt.P.copy(), obs.drift_llr)
    real = obs.alt._compute_filter
    obs.alt._compute_filter = lambda y, u, first, aid=None: {**real(y, u, first, aid),
                                                             "gamma": np.full(3, np.nan)}
    out = obs.step(data.y[30], data.u[29])
    assert not out.ok and "'gamma' became non-finite" in out.status
    np.testing.assert_array_equal(obs.gamma, before[0])
    np.testing.assert_array_equal(obs.alt.gamma, before[1])
    np.testing.assert_array_equal(obs.alt.P, before[2])
    assert obs.drift_llr == before[3]
    del obs.alt._compute_filter
    assert obs.step(data.y[31], data.u[30]).ok


def test_dual_ekf_fmu_drift_select_output(fmu_path):
    """The DualEKF FMU: parameters drift_select*, output 'drift_selected' equal to the
    library's at every step; true (drift-aware) at the start, false at the end."""
    data = data_for(0.0, steps=600)
    obs = DualEKF(P, SELECT)
    fmu = FMUInstance(fmu_path("DualEKF"), "dsel")
    seen = []
    try:
        assert fmu.initialize({"drift_aware": True, "drift_select": True,
                               "forgetting": "change_triggered",
                               "drift_select_rho": 0.995,
                               "drift_select_threshold": 5.0,
                               "drift_select_min_s": 10.0}) == OK, fmu.messages()
        for k, got, out in lockstep(fmu, obs, data,
                                    ["drift_selected", "gamma_hat[2]", "d_hat.x"], TS):
            assert got == [out.drift_selected, out.gamma_hat[1], out.d_hat[0]], k
            seen.append(got[0])
        assert seen[0] and not seen[-1]
    finally:
        fmu.terminate()


def test_dual_ekf_fmu_refuses_drift_select_without_drift_states(fmu_path):
    fmu = FMUInstance(fmu_path("DualEKF"), "dsel_bad")
    try:
        assert fmu.initialize({"drift_select": True,
                               "forgetting": "change_triggered"}) != OK
        assert any("drift_aware" in m for m in fmu.messages())
    finally:
        fmu.terminate()
