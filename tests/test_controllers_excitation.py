"""Information-gated excitation of MPC-RNN and NMPC (docs/controllers.md,
"Information-gated excitation"): the gate, the signals, bit-for-bit off, FMU = library,
the scenario wiring and files."""

import dataclasses
import math

import numpy as np
import pytest

from auvftc.controllers import (MPCNPL, NMPC, ExcitationSettings, MPCSettings,
                                NMPCSettings)
from auvftc.controllers.excitation import Excitation
from auvftc.errors import ConfigError, InputError
from auvftc.experiments.experiment import (gain_scale, loop_connections, model_io,
                                           run_fmu, run_in_process, run_specs)
from auvftc.experiments.scenario import load_scenario
from auvftc.fmi.host import OK, FMUInstance
from auvftc.model.vehicle import load_vehicle

TS = 0.2
X = np.array([1.2, 2.3, 1.0, 0.1, 0.02, 0.0])
G = np.array([0.5, 1.0, 0.75])
ON = {"enabled": True}
AFD = "AFT MPC-RNN + active fault diagnosis"


def gate(**kw):
    return Excitation(ExcitationSettings(enabled=True, **kw), TS)


def test_gate_zero_below_sd_off_full_after_ramp_forced_by_adapting():
    e = gate()                                    # sd_off 0.006, sd_on 0.010, ramp 2 s
    for _ in range(20):
        assert e.update(np.array([0.0059 ** 2, 1e-6, 0.0]), False).tolist() == [0.0, 0.0]
    levels = [e.update(np.full(3, 0.010 ** 2), False)[0] for _ in range(12)]
    assert levels[-3:] == [1.0, 1.0, 1.0] and levels[8] < 1.0 == levels[9]   # 2 s = 10 samples
    assert np.allclose(np.diff(levels[:10]), TS / 2.0)                      # rate limit
    e = gate()
    assert e.update(np.full(3, 0.008 ** 2), False)[0] == pytest.approx(0.1)   # ramping to 0.5
    for _ in range(10):
        e.update(np.full(3, 0.008 ** 2), False)
    assert e.level[0] == 0.5
    e = gate()                                    # adapting: full level whatever Pw_diag
    for _ in range(10):
        e.update(np.zeros(3), True)
    assert e.level.tolist() == [1.0, 1.0]
    for _ in range(10):                           # and back to exactly 0 after it
        e.update(np.zeros(3), False)
    assert e.level.tolist() == [0.0, 0.0]
    # per channel: Pw_diag_3 gates the heading, Pw_diag_1,2 the x/y dither
    e = gate(gating="per_channel", ramp_s=0.0)
    assert e.update(np.array([1e-6, 1e-3, 1e-6]), False).tolist() == [0.0, 1.0]


def test_xy_amplitude_follows_gamma_hat_through_the_ramp_with_its_floor():
    """xy_scale = "gamma_hat": the x/y target is the gate's times
    clip(max(gamma_hat_1, gamma_hat_2), xy_scale_min, 1); the heading's is not scaled;
    the level reaches it through the same rate limit."""
    full = np.full(3, 0.02 ** 2)
    e = gate(ramp_s=0.0, xy_scale="gamma_hat", xy_scale_min=0.3)
    for g, want in [([0.5, 0.8, 0.1], 0.8), ([0.1, 0.2, 1.0], 0.3), ([1.1, 0.2, 0.1], 1.0),
                    ([0.45, 0.3, 1.0], 0.45)]:
        assert e.update(full, False, np.array(g)).tolist() == [1.0, want], g
    # adapting: full gate, the x/y scale at its floor whatever gamma_hat says
    assert e.update(full, True, np.array([0.9, 0.1, 0.1])).tolist() == [1.0, 0.3]
    assert e.update(np.zeros(3), False, np.array([1.0, 1.0, 1.0])).tolist() == [0.0, 0.0]
    assert e.update(full, False, None).tolist() == [1.0, 1.0]    # no estimate: unscaled
    e = gate(xy_scale="gamma_hat")                 # ramp 2 s: 0.1 per sample, up to 0.45
    levels = [e.update(full, False, np.array([0.45, 0.2, 1.0]))[1] for _ in range(6)]
    assert levels == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.45, 0.45], abs=1e-12)
    assert gate(ramp_s=0.0, xy_scale_min=0.3).update(         # "fixed" (the default)
        full, False, np.array([0.1] * 3)).tolist() == [1.0, 1.0]
    # the controller hands its gamma_hat to the gate
    ctrl = MPCNPL(load_vehicle(), MPCSettings.preset(
        "E4", excitation={"enabled": True, "ramp_s": 0.0, "xy_scale": "gamma_hat"}))
    ctrl.step(X, np.array([0.5, 0.6, 1.0]), 0.0, Pw_diag=full)
    assert ctrl.excitation_level.tolist() == [1.0, 0.6]
    for table, needle in [({"xy_scale": "gamma"}, "xy_scale"),
                          ({"xy_scale_min": 1.5}, "xy_scale_min"),
                          ({"xy_scale_min": -0.1}, "xy_scale_min")]:
        with pytest.raises(ConfigError, match=needle):
            MPCSettings.from_dict({"preset": "E4", "excitation": table})


def test_velocity_references_are_the_derivatives_of_the_added_signals():
    ctrl = MPCNPL(load_vehicle(), MPCSettings.preset("E4", excitation=ON))
    ctrl.excitation.level[:] = (0.7, 0.9)
    t = np.arange(0.0, 40.0, 1e-3)
    r = ctrl.reference_preview(t)
    d = r - ctrl.reference.preview(t)
    h = t[1] - t[0]
    fd = (d[2:, :3] - d[:-2, :3]) / (2 * h)                      # d/dt of x_d, y_d, psi_d
    psi = r[1:-1, 2]
    u = np.cos(psi) * fd[:, 0] + np.sin(psi) * fd[:, 1]          # J(psi_r)^T [x', y']
    v = -np.sin(psi) * fd[:, 0] + np.cos(psi) * fd[:, 1]
    for got, want in ((d[1:-1, 3], u), (d[1:-1, 4], v), (d[1:-1, 5], fd[:, 2])):
        assert np.max(np.abs(got - want)) < 1e-6
    # rms of each added signal: level x the rms asked for (long window)
    t = np.arange(0.0, 2000.0, 0.05)
    sig = ctrl.excitation.signals(t)
    assert np.sqrt(np.mean(sig["psi"] ** 2)) == pytest.approx(0.04, rel=0.01)
    assert np.sqrt(np.mean(sig["x"] ** 2)) == pytest.approx(0.05, rel=0.01)
    assert np.sqrt(np.mean(sig["y"] ** 2)) == pytest.approx(0.05, rel=0.01)


@pytest.mark.parametrize("cls, scls", [(MPCNPL, MPCSettings), (NMPC, NMPCSettings)])
def test_excitation_off_or_gated_off_is_bit_for_bit_the_plain_controller(cls, scls):
    p = load_vehicle()
    plain = cls(p, scls.preset("E4"))
    off = cls(p, scls.preset("E4"))                       # off: gate inputs ignored
    gated = cls(p, scls.preset("E4", excitation=ON))      # on, but sigma < sd_off
    assert plain.excitation is None and scls().excitation.enabled is False
    for k in range(6):
        a = plain.step(X, G, k * TS)
        b = off.step(X, G, k * TS, Pw_diag=[1.0, 1.0, 1.0], adapting=True)
        c = gated.step(X, G, k * TS, Pw_diag=[1e-5, 1e-5, 1e-5], adapting=False)
        assert a.tau_cmd.tolist() == b.tau_cmd.tolist() == c.tau_cmd.tolist()
    on = cls(p, scls.preset("E4", excitation=ON))
    outs = [on.step(X, G, k * TS, Pw_diag=[1e-2] * 3).tau_cmd for k in range(6)]
    assert on.excitation_level.tolist() == [0.6, 0.6]
    assert not np.array_equal(outs[-1], a.tau_cmd)        # the dither changes the command


def test_gate_inputs_are_checked_and_settings_validated():
    ctrl = MPCNPL(load_vehicle(), MPCSettings.preset("E4", excitation=ON))
    for kw, needle in [({"Pw_diag": [1e-4, math.nan, 0.0]}, "Pw_diag"),
                       ({"Pw_diag": [1e-4, -1e-4, 0.0]}, "Pw_diag"),
                       ({"adapting": "yes"}, "adapting")]:
        with pytest.raises(InputError, match=needle):
            ctrl.step(X, G, 0.0, **kw)
    assert ctrl.excitation_level.tolist() == [0.0, 0.0]
    s = MPCSettings.from_dict({"preset": "E4", "excitation": {"enabled": True,
                                                               "gating": "per_channel"}})
    assert MPCSettings.from_dict(s.to_dict()) == s and s.excitation.psi_rms == 0.04
    for table, needle in [({"enabled": True, "psi_amp": 1.0}, "psi_amp"),
                          ({"sd_on": 0.001}, "sd_on"),
                          ({"xy_phases": [0.0]}, "xy_phases"),
                          ({"psi_omegas": [20.0]}, "psi_omegas"),     # above pi / Ts
                          ({"ramp_s": -1.0}, "ramp_s")]:
        with pytest.raises(ConfigError, match=needle):
            NMPCSettings.from_dict({"excitation": table})


@pytest.mark.parametrize("fmu_name, kind", [("MPCRNN", "mpc"), ("NMPC", "nmpc")])
def test_controller_fmu_with_excitation_reproduces_library(fmu_path, fmu_name, kind):
    cls, scls = (MPCNPL, MPCSettings) if kind == "mpc" else (NMPC, NMPCSettings)
    # the x/y amplitude follows gamma_hat_2 = 1 - 0.015 k (floor 0.7, the floor while adapting)
    ctrl = cls(load_vehicle(), scls.preset("E4", excitation={
        "enabled": True, "ramp_s": 1.0, "xy_scale": "gamma_hat", "xy_scale_min": 0.7}))
    fmu = FMUInstance(fmu_path(fmu_name), "exc")
    try:
        text = ('preset = "E4"\nexcitation = {enabled = true, ramp_s = 1.0, '
                'xy_scale = "gamma_hat", xy_scale_min = 0.7}\n')
        assert fmu.initialize({"settings": text}) == OK and not fmu.messages()
        for k in range(24):
            pw = [0.02 ** 2, 0.0, 0.0] if 4 <= k < 12 else [1e-6, 0.0, 0.0]
            adapting = k >= 18
            x, g = X + 0.01 * k, np.array([0.5, 1.0 - 0.015 * k, 0.75])
            fmu.set({**{f"x_hat.{s}": v for s, v in zip("x y psi u v r".split(), x)},
                     **{f"gamma_hat[{i + 1}]": v for i, v in enumerate(g)},
                     **{f"Pw_diag[{i + 1}]": v for i, v in enumerate(pw)},
                     "adapting": adapting})
            assert fmu.do_step(TS, k * TS) == OK
            out = ctrl.step(x, g, k * TS, Pw_diag=pw, adapting=adapting)
            assert fmu.get(["tau_cmd.X", "tau_cmd.Y", "tau_cmd.N"]) == out.tau_cmd.tolist(), k
            level = fmu.get(["excitation_level.psi", "excitation_level.xy"])
            assert level == ctrl.excitation_level.tolist(), k
            if 8 <= k < 12:                            # past the ramp: gamma_hat_2
                assert level == [1.0, pytest.approx(g[1], abs=1e-12)], k
        assert level == [1.0, 0.7]
    finally:
        fmu.terminate()


def test_scenarios_load_and_wire_the_gate_only_where_it_is_used(fmu_dir):
    fmus = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    for name in ("default", "e4_1", "e4_2"):
        v = {x.name: x for x in load_scenario(name).variants}[AFD]
        assert v.observer_settings["forgetting"] == "change_triggered"
        assert v.controller_settings["excitation"]["enabled"] is True
    scn = load_scenario("e4_2")
    assert scn.cases["none"] == (1.0, 1.0, 1.0)
    scn = dataclasses.replace(scn, cases={"G5": scn.cases["G5"]}, drift=(0.0,), runs=1)
    for spec in run_specs(scn):
        pairs = {(c.src_unit + "." + c.src_var, c.dst_unit + "." + c.dst_var)
                 for c in loop_connections(scn, spec, model_io(fmus, spec))}
        wired = ("observer.Pw_diag[2]", "controller.Pw_diag[2]") in pairs and \
            ("observer.adapting", "controller.adapting") in pairs
        assert wired == (spec.variant.name == AFD), spec.variant.name
    mm = load_scenario("e4_2_mismatch")
    plants = {v.plant_model for v in mm.variants}
    assert plants == {None, "mismatch/thesis_code_md130", "mismatch/thesis_code_md070",
                      "mismatch/thesis_code_quad"}
    nominal = load_vehicle(mm.model)
    assert [gain_scale(load_vehicle(m), nominal) for m in sorted(plants - {None})] == \
        [0.7, 1.3, None]


def test_scenario_validation_names_bad_excitation_and_plant_model_keys(tmp_path):
    from auvftc.config import load_toml
    from auvftc.experiments.scenario import scenario_from_dict
    from auvftc.paths import SCENARIOS_DIR
    for mutate, needle in [
            (lambda v: v["controller_settings"]["excitation"].update(psi_amp=1.0), "psi_amp"),
            (lambda v: v["controller_settings"]["excitation"].update(sd_off=0.02), "sd_on"),
            (lambda v: v.update(plant_model=3), "plant_model")]:
        data = load_toml(SCENARIOS_DIR / "default.toml")
        mutate([v for v in data["variants"] if v["name"] == AFD][0])
        with pytest.raises(ConfigError) as exc:
            scenario_from_dict(data, tmp_path / "bad.toml")
        assert needle in str(exc.value) and "variant" in str(exc.value), str(exc.value)


def test_master_equals_in_process_with_excitation_and_mismatch(fmu_dir):
    fmus = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    scn = load_scenario("e4_2_mismatch")
    variant = {v.name: v for v in scn.variants}[f"{AFD}, plant M,D x1.3"]
    scn = dataclasses.replace(scn, T=8.0, runs=1, variants=(variant,),
                              cases={"G5": scn.cases["G5"]}, onset=2.0)
    spec, = run_specs(scn)
    a, b = run_fmu(scn, spec, fmus), run_in_process(scn, spec)
    assert b["controller.excitation_level.psi"][-1] == 1.0      # adapting from t_0
    assert np.allclose(b["ref.gamma_eff[1]"], b["faults.gamma_true[1]"] / 1.3, rtol=1e-15)
    common = sorted(set(a) & set(b) - {"observer.step_time", "controller.solve_time"})
    assert "controller.excitation_level.xy" in common and "ref.gamma_eff[3]" in common
    for col in common:
        scale = max(1.0, float(np.max(np.abs(b[col]))))
        assert np.max(np.abs(a[col] - b[col])) <= 1e-12 * scale, col
