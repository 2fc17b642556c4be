"""Shared by the observer FMU tests: the DualEKF FMU and the library observer stepped in
lockstep on the same open-loop data."""

from auvftc.fmi.host import OK

STATES = ["x", "y", "psi", "u", "v", "r"]
INPUTS = ["X", "Y", "N"]


def lockstep(fmu, obs, data, names, Ts=0.2):
    """Per sample k: (k, the FMU's values of ``names``, the library's ObserverOutput),
    both given y(t_k) and u(k-1) (u(0) at k = 0); the FMU's step is asserted OK."""
    for k in range(len(data.t)):
        u = data.u[k - 1] if k else data.u[0]
        fmu.set({**{f"y.{s}": v for s, v in zip(STATES, data.y[k])},
                 **{f"u.{n}": v for n, v in zip(INPUTS, u)}})
        assert fmu.do_step(Ts, k * Ts) == OK, k
        yield k, fmu.get(names), obs.step(data.y[k], u)
