"""The peers family of ``auvftc bench`` (src/auvftc/bench/peers.py): do-mpc and CasADi
on the E3.1 problem beside our controllers.

One tiny run (N = 3, Nu in (1, 2), 5 samples) through ``run_bench`` with ``only =
("peers",)``: the formulation checks hold (do-mpc's model predicts as
``simulate_inputs`` to 1e-9, do-mpc's optimum equals our NMPC's to 1e-6, CasADi's QP
data equal ``MPCNPL.build_problem`` to 1e-9 and its optimum DAQP's and our network's to
1e-6) and every contract key is there. No timing is asserted. Skipped only without the
``peers`` extra (it is in the ``test`` extra, so CI runs it); the skip path itself is
tested everywhere.
"""

from __future__ import annotations

import json
import math

import pytest

from auvftc.bench import BenchConfig, format_tables, run_bench
from auvftc.bench import peers as peers_mod
from auvftc.errors import ConfigError

TINY = BenchConfig(only=("peers",), peers_N=(3,), peers_Nu=(1, 2), peers_steps=5,
                   figures=False)

ROW_KEYS = {"controller", "N", "Nu", "cpu_ms_median", "cpu_ms_p95", "wall_ms_median",
            "wall_ms_p95", "status"}
DOC_KEYS = {"rows", "checks", "ratio_nmpc_dompc", "ratio_nmpc_dompc_cases",
            "ratio_mpcrnn_casadi_qp", "ratio_mpcrnn_casadi_qp_cases", "trajectory_diff_m",
            "max_input_violation", "skipped", "failed"}


@pytest.fixture(scope="module")
def peers(tmp_path_factory):
    ok, why = peers_mod.peers_available()
    if not ok:
        pytest.skip(f"the peers extra is missing ({why})")
    out = tmp_path_factory.mktemp("peers") / "bench"
    messages: list[str] = []
    doc = run_bench(out, config=TINY, log=messages.append)
    return doc, out, messages


def test_formulation_checks(peers):
    doc = peers[0]["peers"]
    assert doc["skipped"] is None and doc["failed"] is None, doc["failed"]
    c = doc["checks"]
    assert c["ok"] is True
    assert c["prediction"]["ok"] and c["prediction"]["max_rel_diff"] <= 1e-9
    assert [(o["N"], o["Nu"]) for o in c["optimum"]] == [(3, 1), (3, 2)]
    for o in c["optimum"]:
        assert o["rel_diff"] <= 1e-6, o
        # the two objectives are one function: do-mpc's of its plan is ours of it
        assert o["cost_function_rel_diff"] <= 1e-9, o
        assert o["dompc_cost"] > 0 and o["nmpc_cost"] > 0
    assert [(q["N"], q["Nu"]) for q in c["qp"]] == [(3, 1), (3, 2)]
    for q in c["qp"]:
        assert q["samples"] == TINY.peers_steps and q["unsolved"] == 0
        assert q["H_max_rel_diff"] <= 1e-9 and q["f_max_rel_diff"] <= 1e-9, q
        assert q["du_max_rel_diff_daqp"] <= 1e-6 and q["du_max_rel_diff_rnn"] <= 1e-6, q


def test_keys_and_rows(peers):
    full, out, messages = peers
    doc = full["peers"]
    assert DOC_KEYS <= set(doc), DOC_KEYS - set(doc)
    assert set(full) >= {"machine", "settings", "peers", "targets", "total_s"}
    assert "controller" not in full and "qp" not in full        # only the peers ran
    rows = doc["rows"]
    assert {(r["N"], r["Nu"]) for r in rows} == {(3, 1), (3, 2)}
    assert [r["controller"] for r in rows if (r["N"], r["Nu"]) == (3, 1)] == \
        list(peers_mod.CONTROLLERS)
    for r in rows:
        assert ROW_KEYS <= set(r), ROW_KEYS - set(r)
        if r["status"] == "ok":
            assert r["steps"] == TINY.peers_steps
            for key in ("cpu_ms_median", "cpu_ms_p95", "wall_ms_median", "wall_ms_p95"):
                assert math.isfinite(r[key]) and r[key] >= 0, (r["controller"], key)
        else:           # a colleague's option that does not run yet: says why
            assert r["status"].startswith("unavailable: ") and r["cpu_ms_median"] is None
    ok = {r["controller"] for r in rows if r["status"] == "ok"}
    assert {"mpc-rnn", "nmpc-lm", "do-mpc", "casadi-qp-qrqp"} <= ok
    assert set(doc["ratio_mpcrnn_casadi_qp_cases"]) == {"N=3,Nu=1", "N=3,Nu=2"}
    assert doc["ratio_mpcrnn_casadi_qp"] == max(doc["ratio_mpcrnn_casadi_qp_cases"].values())
    if "nmpc-sqp" in ok:
        assert doc["ratio_nmpc_dompc"] == max(doc["ratio_nmpc_dompc_cases"].values())
        assert doc["trajectory_diff_m"] >= 0
    assert doc["max_input_violation"] >= 0
    names = {t["name"] for t in full["targets"]}
    assert any(n.startswith("peers: SQP NMPC / do-mpc") for n in names)
    assert json.loads((out / "bench.json").read_text())["peers"]["rows"]    # strict JSON
    text = format_tables(full)
    assert "Peers (E3.1" in text and "checks ok" in text
    assert not (out / "growth.png").exists()


def test_skipped_without_the_extra(monkeypatch):
    """No do-mpc/casadi: one clear line, the keys with no values, no traceback."""
    monkeypatch.setattr(peers_mod, "peers_available",
                        lambda: (False, peers_mod.SKIP_REASON))
    messages: list[str] = []
    doc = peers_mod.bench_peers(TINY, messages.append)
    assert messages == ["peers: skipped, do-mpc/casadi not installed: "
                        "pip install -e '.[peers]'"]
    assert doc["skipped"] and DOC_KEYS <= set(doc) and doc["rows"] == []
    from auvftc.bench import machine_info
    full = {"machine": machine_info(), "settings": TINY.to_dict(), "peers": doc}
    from auvftc.bench.tables import targets
    full["targets"] = targets(full)
    assert all(t["met"] is None for t in full["targets"])
    assert "Peers: skipped, do-mpc/casadi not installed" in format_tables(full)


def test_config_and_cli():
    with pytest.raises(ConfigError, match="family"):
        BenchConfig(only=("nonsense",))
    with pytest.raises(ConfigError, match="peers_N"):
        BenchConfig(peers_N=(1,), peers_Nu=(5,))
    full, quick = BenchConfig.preset(), BenchConfig.preset(quick=True)
    assert full.peers_cases() == quick.peers_cases() == [
        (9, 1), (9, 5), (20, 1), (20, 5), (40, 1), (40, 5)]
    assert (full.peers_steps, quick.peers_steps) == (100, 20)
    from auvftc.cli import build_parser
    args = build_parser().parse_args(["bench", "--only", "peers", "--only", "qp,fmu"])
    assert args.only == ["peers", "qp,fmu"]
