"""Fault detection test on gamma_hat and Pw (docs/observers.md, FDI)."""

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.observers import NOT_DETECTED, FaultDetector, FDISettings

TS = 0.2


def feed(det, gammas, pw=1e-4, t0=0.0):
    out = None
    for k, g in enumerate(gammas):
        out = det.step(t0 + k * TS, np.asarray(g, dtype=float), np.full(3, pw))
    return out


def test_detects_after_hold_and_reports_completion_time():
    det = FaultDetector(FDISettings(threshold=0.1, k_sigma=3.0, hold_time=1.0), TS)
    assert det.hold == 5
    g = [[1.0, 1.0, 1.0]] * 10 + [[0.5, 1.0, 0.95]] * 4
    flags, td = feed(det, g)
    assert flags == (False, False, False) and td == (NOT_DETECTED,) * 3
    flags, td = det.step(14 * TS, np.array([0.5, 1.0, 0.95]), np.full(3, 1e-4))
    assert flags == (True, False, False)               # 5th consecutive sample
    assert td[0] == pytest.approx(14 * TS) and td[1:] == (-1.0, -1.0)


def test_interrupted_run_restarts_the_count():
    det = FaultDetector(FDISettings(hold_time=1.0), TS)
    g = [[0.5, 1, 1]] * 4 + [[0.95, 1, 1]] + [[0.5, 1, 1]] * 4
    flags, _ = feed(det, g)
    assert not flags[0]
    flags, _ = det.step(9 * TS, np.array([0.5, 1, 1]), np.full(3, 1e-4))
    assert flags[0]


def test_k_sigma_blocks_uncertain_estimates():
    """A large loss with a large Pw (unconverged / unexcited) is not a detection."""
    det = FaultDetector(FDISettings(threshold=0.1, k_sigma=3.0, hold_time=0.2), TS)
    flags, _ = feed(det, [[0.5, 0.5, 0.5]] * 20, pw=0.04)     # 3 sigma = 0.6 > 0.5
    assert flags == (False, False, False)
    flags, _ = feed(det, [[0.5, 0.5, 0.5]] * 2, pw=0.01)      # 3 sigma = 0.3 < 0.5
    assert flags == (True, True, True)


def test_threshold_blocks_small_losses():
    det = FaultDetector(FDISettings(threshold=0.1, hold_time=0.2), TS)
    flags, _ = feed(det, [[0.91, 0.91, 0.91]] * 50, pw=1e-8)
    assert flags == (False, False, False)


def test_latch_and_unlatch():
    latched = FaultDetector(FDISettings(hold_time=0.4, latch=True), TS)
    free = FaultDetector(FDISettings(hold_time=0.4, latch=False), TS)
    seq = [[0.5, 1, 1]] * 3 + [[1.0, 1, 1]] * 3
    assert feed(latched, seq)[0][0]
    flags, td = feed(free, seq)
    assert not flags[0] and td[0] == pytest.approx(TS)     # cleared; last detection kept
    latched.reset()
    assert latched.step(0.0, np.ones(3), np.ones(3)) == ((False,) * 3, (-1.0,) * 3)


def test_disabled_never_detects():
    det = FaultDetector(FDISettings(enabled=False), TS)
    flags, td = feed(det, [[0.1, 0.1, 0.1]] * 50, pw=1e-8)
    assert flags == (False,) * 3 and td == (-1.0,) * 3


def test_no_nan_in_outputs():
    det = FaultDetector(FDISettings(), TS)
    flags, td = feed(det, [[0.2, 1, 1]] * 10, pw=1e-6)
    assert all(np.isfinite(td)) and all(isinstance(b, bool) for b in flags)


@pytest.mark.parametrize("data, key", [({"threshold": 0.0}, "threshold"),
                                       ({"k_sigma": -1}, "k_sigma"),
                                       ({"hold_time": -0.1}, "hold_time"),
                                       ({"latch": "yes"}, "latch"),
                                       ({"hold": 1.0}, "hold")])
def test_bad_settings(data, key):
    with pytest.raises(ConfigError, match=key):
        FDISettings.from_dict(data)
