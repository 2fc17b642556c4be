"""No controller ever commands beyond the vehicle's input limits (docs/spec.md §4.6, §6):
every controller and form, over random states, effectiveness and references that drive
the inputs into saturation, a few closed-loop samples each (seeded: the same cases every
run). The bound is exact (no tolerance): the commands are saturated, never relaxed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.controllers import (MPCNPL, NMPC, LinearMPC, LMPCSettings, MPCSettings,
                                NMPCSettings)
from auvftc.model import dynamics
from auvftc.model.vehicle import load_vehicle

P = load_vehicle()

CASES = {
    **{f"mpc-rnn/{lin}/{qp}": (MPCNPL, MPCSettings, {"linearisation": lin, "qp_backend": qp})
       for lin in ("point", "trajectory", "trajectory_repeated")
       for qp in ("rnn", "daqp", "osqp")},
    "mpc-rnn/reference kernel": (MPCNPL, MPCSettings, {"kernel": "reference"}),
    "nmpc/lm": (NMPC, NMPCSettings, {"solver": "lm"}),
    "nmpc/sqp": (NMPC, NMPCSettings, {"solver": "sqp"}),
    "nmpc/sqp rti": (NMPC, NMPCSettings, {"solver": "sqp", "rti": True}),
    "lmpc": (LinearMPC, LMPCSettings, {}),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_commands_stay_within_the_input_limits(name):
    cls, settings_cls, extra = CASES[name]
    rng = np.random.default_rng(sum(map(ord, name)))
    commands = []
    for case in range(6):
        point = [float(v) for v in rng.uniform(-30, 30, 2)] + [float(rng.uniform(-4, 4))]
        s = settings_cls.preset("E3.1", N=int(rng.integers(3, 15)), Nu=int(rng.integers(1, 4)),
                                reference={"kind": "setpoint", "point": point}, **extra)
        ctrl = cls(P, s)
        x = np.array([*rng.normal(0, 5, 2), rng.uniform(-math.pi, math.pi),
                      rng.uniform(-1.5, 2.5), rng.normal(0, 0.5), rng.normal(0, 0.3)])
        g = rng.uniform(0.2, 1.0, 3)
        for k in range(4):
            out = ctrl.step(x, g, 0.2 * k)
            commands.append(out.tau_cmd)
            x = dynamics.integrate(P, x, out.tau_cmd, 0.2, gamma=g, substeps=2)
    u = np.array(commands)
    assert np.all(u >= P.tau_min) and np.all(u <= P.tau_max), (u.min(0), u.max(0))
    # the cases reach the limits (otherwise they would test nothing)
    assert np.any(np.isclose(u, P.tau_min) | np.isclose(u, P.tau_max))
