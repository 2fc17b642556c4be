"""Small scenarios for the issue-14 tests (executors, results, interrupts, sweeps)."""

from __future__ import annotations

from pathlib import Path

EKF = """
[[variants]]
name = "MPC-RNN + EKF"
observer = "ExtendedKalmanFilter"
controller = "MPCRNN"
controller_settings = { preset = "E4", qp_backend = "rnn" }
"""

DUAL = """
[[variants]]
name = "AFT MPC-RNN + dual EKF"
observer = "DualEKF"
controller = "MPCRNN"
controller_settings = { preset = "E4", qp_backend = "rnn" }
"""


def scenario_text(*, name: str = "tiny", T: float = 0.6, runs: int = 2, seed: int = 1,
                  drift: str = "[0.0]", cases: str = 'G = [0.5, 1.0, 1.0]',
                  extra: str = "", variants: str = EKF + DUAL, onset: float = 0.2) -> str:
    return (f'name = "{name}"\nTs = 0.2\nT = {T}\nruns = {runs}\nseed = {seed}\n'
            f'drift = {drift}\n{extra}\n[reference]\nkind = "cosine"\n'
            f'[faults]\nonset = {onset}\n[faults.cases]\n{cases}\n{variants}')


def write_scenario(folder: Path, text: str | None = None, name: str = "tiny.toml",
                   **kw) -> Path:
    path = Path(folder) / name
    path.write_text(scenario_text(**kw) if text is None else text)
    return path


#: columns of runs.parquet that hold measured times (differ from run to run)
TIMING = ("wall_s", "cpu_s", "metrics")


def comparable_rows(table) -> list[dict]:
    """runs.parquet rows without the timing columns (and metrics JSON)."""
    out = []
    for row in table.to_pylist():
        out.append({k: v for k, v in row.items() if k not in TIMING and
                    not k.startswith(("controller_ms.", "observer_ms."))})
    return out
