"""Vehicle parameters (SPEC §1): a frozen dataclass, loaded and validated from TOML.

Units: M [kg, kg·m, kg·m²] (rows/cols ordered surge, sway, yaw), D_lin [kg/s, kg·m/s,
kg·m²/s], D_quad [kg/m, kg/m, kg·m²] for the |u|u, |v|v, |r|r terms, force limits
[N, N, N·m], r_max [rad/s], psi_max [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config import as_array, as_float, check_keys, frozen, load_toml
from ..errors import ConfigError
from ..paths import MODELS_DIR

#: Directory of the model files shipped with the project (``models/`` at the top level).
#: Name of the default vehicle model (appendix A code, which produced the thesis tables).
DEFAULT_MODEL = "thesis_code"


@dataclass(frozen=True)
class VehicleParams:
    """3-DOF horizontal-plane AUV parameters (SPEC §1, thesis eq. 2.10).

    Attributes:
        name: model name.
        M: (3, 3) inertia incl. added mass, symmetric positive definite, structure
            [[m11, 0, 0], [0, m22, m23], [0, m23, m33]] [kg, kg·m, kg·m²].
        D_lin: (3, 3) linear damping [kg/s ...]; D(nu) = D_lin + diag(D_quad * |nu|).
        D_quad: (3,) quadratic damping magnitudes (>= 0) [kg/m, kg/m, kg·m²].
        tau_min, tau_max: (3,) actuator limits [N, N, N·m].
        r_max: yaw-rate bound used as an MPC state constraint [rad/s] (Table 3.1).
        psi_max: heading bound used as an MPC state constraint [rad] (Table 3.1).
    """

    name: str
    M: np.ndarray
    D_lin: np.ndarray
    D_quad: np.ndarray
    tau_min: np.ndarray
    tau_max: np.ndarray
    r_max: float = math.pi / 6
    psi_max: float = 2 * math.pi
    M_inv: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        M = frozen(self.M)
        if M.shape != (3, 3) or not np.isfinite(M).all():
            raise ConfigError(f"vehicle '{self.name}': 'M' must be a finite 3x3 matrix")
        if M[0, 1] != 0 or M[0, 2] != 0 or M[1, 0] != 0 or M[2, 0] != 0:
            raise ConfigError(
                f"vehicle '{self.name}': 'M' must have the 3-DOF structure "
                "[[m11,0,0],[0,m22,m23],[0,m23,m33]] (surge decoupled)")
        if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, abs(M).max())):
            raise ConfigError(f"vehicle '{self.name}': 'M' must be symmetric, got {M.tolist()}")
        if (np.diag(M) <= 0).any():
            raise ConfigError(
                f"vehicle '{self.name}': 'M' diagonal (masses m11, m22, m33) must be positive, "
                f"got {np.diag(M).tolist()}")
        if np.linalg.eigvalsh(M).min() <= 0:
            raise ConfigError(
                f"vehicle '{self.name}': 'M' must be positive definite "
                f"(eigenvalues {np.linalg.eigvalsh(M).tolist()})")
        D_lin = frozen(self.D_lin)
        if D_lin.shape != (3, 3) or not np.isfinite(D_lin).all():
            raise ConfigError(f"vehicle '{self.name}': 'D_lin' must be a finite 3x3 matrix")
        if np.linalg.eigvalsh(0.5 * (D_lin + D_lin.T)).min() < 0:
            raise ConfigError(
                f"vehicle '{self.name}': 'D_lin' must be dissipative (symmetric part "
                "positive semidefinite)")
        D_quad = frozen(self.D_quad)
        if D_quad.shape != (3,) or not np.isfinite(D_quad).all() or (D_quad < 0).any():
            raise ConfigError(
                f"vehicle '{self.name}': 'D_quad' must be 3 finite non-negative values")
        tau_min, tau_max = frozen(self.tau_min), frozen(self.tau_max)
        if tau_min.shape != (3,) or tau_max.shape != (3,) or not (tau_min < tau_max).all():
            raise ConfigError(
                f"vehicle '{self.name}': 'tau_min' < 'tau_max' required elementwise, "
                f"got {tau_min.tolist()} and {tau_max.tolist()}")
        if not (self.r_max > 0 and self.psi_max > 0):
            raise ConfigError(f"vehicle '{self.name}': 'r_max' and 'psi_max' must be positive")
        for name, value in (("M", M), ("D_lin", D_lin), ("D_quad", D_quad),
                            ("tau_min", tau_min), ("tau_max", tau_max),
                            ("M_inv", frozen(np.linalg.inv(M)))):
            object.__setattr__(self, name, value)

    def replace(self, **changes: Any) -> "VehicleParams":
        """A copy with some fields changed (validated again)."""
        values = {k: getattr(self, k) for k in
                  ("name", "M", "D_lin", "D_quad", "tau_min", "tau_max", "r_max", "psi_max")}
        values.update(changes)
        return VehicleParams(**values)


_TOP_KEYS = ("name", "description", "mass", "damping", "limits")


def vehicle_from_dict(data: Mapping[str, Any], where: str = "vehicle") -> VehicleParams:
    """Build VehicleParams from a parsed model file (the layout of ``models/*.toml``)."""
    check_keys(data, _TOP_KEYS, where, required=("mass", "damping", "limits"))
    mass, damp, lim = data["mass"], data["damping"], data["limits"]
    for key, table in (("mass", mass), ("damping", damp), ("limits", lim)):
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where}: '{key}' must be a table")
    check_keys(mass, ("M",), f"{where} [mass]", required=("M",))
    check_keys(damp, ("D_lin", "D_quad"), f"{where} [damping]", required=("D_lin",))
    check_keys(lim, ("tau_min", "tau_max", "r_max", "psi_max"), f"{where} [limits]",
               required=("tau_min", "tau_max"))
    return VehicleParams(
        name=str(data.get("name", where)),
        M=as_array(mass["M"], "mass.M", (3, 3)),
        D_lin=as_array(damp["D_lin"], "damping.D_lin", (3, 3)),
        D_quad=as_array(damp.get("D_quad", [0.0, 0.0, 0.0]), "damping.D_quad", (3,)),
        tau_min=as_array(lim["tau_min"], "limits.tau_min", (3,)),
        tau_max=as_array(lim["tau_max"], "limits.tau_max", (3,)),
        r_max=as_float(lim.get("r_max", math.pi / 6), "limits.r_max", lo=0, lo_open=True),
        psi_max=as_float(lim.get("psi_max", 2 * math.pi), "limits.psi_max", lo=0, lo_open=True),
    )


def resolve_model_path(model: str | Path) -> Path:
    """A model file path: an existing path, or the name of a file in ``models/``."""
    path = Path(model)
    if path.suffix != ".toml" and not path.exists():
        path = MODELS_DIR / f"{model}.toml"
    return path


def load_vehicle(model: str | Path = DEFAULT_MODEL) -> VehicleParams:
    """Load a vehicle model by file path or by name (``thesis_code``, ``thesis_text``).

    Raises ModelFileError if the file is missing, ConfigError if a value is invalid.
    """
    path = resolve_model_path(model)
    return vehicle_from_dict(load_toml(path), where=str(path))
