"""Controllers with a common step interface (SPEC §4, §6, §7).

- :class:`MPCNPL` -- MPC with nonlinear prediction and linearisation, QP solved by the
  recurrent neural network ("MPC-RNN") or OSQP (``qp_backend``);
- :class:`NMPC` -- Levenberg–Marquardt nonlinear MPC (FT-NMPC with gamma_hat);
- :class:`LinearMPC` -- linear MPC with a one-time linearisation (baseline with the KF).

All are constructed as ``Controller(params, settings)`` and stepped with
``step(x_hat, gamma_hat, t) -> ControllerOutput``; see :mod:`.base` and
``docs/controllers.md``.
"""

from .base import Controller, ControllerOutput
from .excitation import Excitation, ExcitationSettings
from .lmpc import LinearMPC
from .mpc import MPCNPL, MPCProblem, impulse_response_G, step_response_G
from .nmpc import NMPC, LMResult
from .reference import (CH4_COSINE, E31_SETPOINT, Cosine, Reference, Setpoint, Waypoints,
                        reference_from_dict)
from .settings import PRESETS, LMPCSettings, MPCSettings, NMPCSettings

#: controller kind -> (class, settings class); used by the FMUs and scenario files
CONTROLLERS = {
    "mpc": (MPCNPL, MPCSettings),
    "nmpc": (NMPC, NMPCSettings),
    "lmpc": (LinearMPC, LMPCSettings),
}



def make_controller(kind: str, params, settings=None) -> Controller:
    """A controller by kind ("mpc" | "nmpc" | "lmpc"); settings may be None (defaults),
    a settings object or a TOML-like table (strict keys, optional ``preset``)."""
    from collections.abc import Mapping

    from ..config import as_choice

    cls, scls = CONTROLLERS[as_choice(kind, "controller.kind", CONTROLLERS)]
    if settings is None:
        settings = scls()
    elif isinstance(settings, Mapping):
        settings = scls.from_dict(settings, where=f"controller ({kind})")
    return cls(params, settings)


__all__ = [
    "Controller", "ControllerOutput", "MPCNPL", "MPCProblem", "NMPC", "LMResult",
    "LinearMPC", "MPCSettings", "NMPCSettings", "LMPCSettings", "PRESETS",
    "Setpoint", "Cosine", "Waypoints", "Reference", "reference_from_dict",
    "E31_SETPOINT", "CH4_COSINE", "step_response_G", "impulse_response_G", "CONTROLLERS",
    "make_controller", "Excitation", "ExcitationSettings",
]
