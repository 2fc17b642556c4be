"""Smoke test of the benchmark machinery (``auvftc bench``, src/auvftc/bench/).

Tiny settings, one run shared by the tests: bench.json's schema, key names and types,
every figure positive and finite, the output files, the results-folder rules and the
CLI wiring. No timing threshold is asserted anywhere (the targets are reported).
"""

from __future__ import annotations

import json
import math

import pytest

from auvftc.bench import BenchConfig, format_tables, run_bench
from auvftc.errors import ConfigError

TINY = BenchConfig(grid_N=(8, 9), grid_Nu=(1, 5), warmup=1, steps=3, repeats=1,
                   e4_warmup=1, e4_steps=3, e3_1_qp_steps=8, e4_2_qp_steps=8,
                   stress_qp_steps=4, fmu_rounds=30, e4_2_steps=6, scale_runs=2,
                   scale_steps=2, scale_executors=("processes",), peers_N=(3,),
                   peers_Nu=(1,), peers_steps=3, nplt_steps=3)

CONTROLLER_KEYS = {"controller", "backend", "N", "Nu", "median_ms", "p95_ms"}
QP_KEYS = {"rnn_ms_median", "osqp_ms_median", "ratio_rnn_osqp", "rnn_iterations_median"}


def positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
        and v > 0


@pytest.fixture(scope="module")
def bench(tmp_path_factory, fmu_dir, standalone_dir):
    """One bench run on this session's Python and standalone FMUs."""
    fmus = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    standalone = {p.stem: p for p in standalone_dir.glob("*.fmu")}
    out = tmp_path_factory.mktemp("bench_out") / "bench"
    messages = []
    doc = run_bench(out, config=TINY, fmus=fmus, standalone_fmus=standalone,
                    log=messages.append)
    return doc, out, fmus, messages


def test_files_written(bench):
    doc, out, _, messages = bench
    for name in ("bench.json", "table.txt", "growth.png", "qp_times.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    on_disk = json.loads((out / "bench.json").read_text())  # strict JSON (no NaN)
    assert on_disk["e4_2_steps"] == doc["e4_2_steps"]
    assert messages, "progress messages go to the log callback"


def test_schema_and_values(bench):
    doc = bench[0]
    for key in ("machine", "qp", "controller", "observer", "fmu_overhead_us_per_call",
                "e4_2_wall_s", "e4_2_steps"):
        assert key in doc, key
    assert QP_KEYS <= set(doc["qp"])
    for key in QP_KEYS - {"rnn_iterations_median"}:
        assert positive(doc["qp"][key]), (key, doc["qp"][key])
    # the compiled network answers a feasible unconstrained optimum in 0 iterations
    assert doc["qp"]["rnn_iterations_median"] >= 0
    assert set(doc["qp"]["streams"]) == {"e3_1", "e4_2"}
    assert doc["qp"]["streams"]["e3_1"]["N"] == 9 and doc["qp"]["streams"]["e3_1"]["Nu"] == 1
    assert doc["qp"]["streams"]["e4_2"]["N"] == 20 and doc["qp"]["streams"]["e4_2"]["Nu"] == 5
    assert doc["qp"]["n_qps"] > 0
    assert positive(doc["qp_stress"]["rnn_ms_median"])

    rows = doc["controller"]
    # (8, 1), (8, 5), (9, 1), (9, 5) for each of the four controller/backend pairs
    assert len(rows) == 4 * 4
    assert {(r["controller"], r["backend"]) for r in rows} == {
        ("mpc-rnn", "rnn"), ("mpc-rnn", "osqp"), ("nmpc", "lm"), ("lmpc", "closed_form")}
    for r in rows + doc["controller_e4_2"]:
        assert CONTROLLER_KEYS <= set(r)
        assert isinstance(r["controller"], str) and isinstance(r["backend"], str)
        assert isinstance(r["N"], int) and isinstance(r["Nu"], int) and r["Nu"] <= r["N"]
        assert positive(r["median_ms"]) and positive(r["p95_ms"])
        assert r["p95_ms"] >= r["median_ms"]
    assert {(r["N"], r["Nu"]) for r in doc["controller_e4_2"]} == {(20, 5)}

    obs = {r["observer"]: r for r in doc["observer"]}
    assert {"ekf", "dual_ekf_recurrent", "dual_ekf_static"} <= set(obs)
    for r in obs.values():
        assert positive(r["median_ms"])

    assert positive(doc["fmu_overhead_us_per_call"])
    assert positive(doc["e4_2_wall_s"])
    assert doc["e4_2_steps"] == TINY.e4_2_steps and isinstance(doc["e4_2_steps"], int)

    m = doc["machine"]
    for key in ("cpu_model", "cores", "python", "numpy", "scipy", "osqp",
                "blas_threads_env", "loadavg"):
        assert key in m, key
    assert len(m["loadavg"]) == 3 and all(math.isfinite(v) for v in m["loadavg"])
    assert isinstance(m["shared_with_other_jobs"], bool)

    for t in doc["targets"]:
        assert set(t) >= {"name", "target", "value", "met"}
        assert t["met"] in (True, False, None)
    # a 6-step master run is not the target's 1000 steps: reported, not judged
    wall = next(t for t in doc["targets"] if "wall" in t["name"])
    assert wall["met"] is None


#: the fast path's contract keys (docs/performance.md, "bench.json"; present in every
#: run; no value is judged here)
KERNEL_KEYS = {"reference_ms_median", "fast_ms_median", "ratio_fast_reference",
               "max_abs_diff", "reference_cpu_ms_median", "fast_cpu_ms_median"}
QP_DAQP_KEYS = {"daqp_ms_median", "ratio_rnn_daqp", "daqp_cpu_ms_median",
                "rnn_cpu_ms_median", "osqp_cpu_ms_median"}
STRESS_KEYS = QP_DAQP_KEYS | {"ratio_rnn_osqp", "ratio_rnn_osqp_p95"}


def test_issue_15_keys(bench):
    doc = bench[0]
    assert KERNEL_KEYS <= set(doc["kernel"]), KERNEL_KEYS - set(doc["kernel"])
    for key in KERNEL_KEYS - {"max_abs_diff"}:
        assert positive(doc["kernel"][key]), (key, doc["kernel"][key])
    assert doc["kernel"]["max_abs_diff"] >= 0.0
    assert doc["kernel"]["growth"] and {"N", "Nu", "fast_ms_median", "fast_cpu_ms_median"} \
        <= set(doc["kernel"]["growth"][0])
    assert QP_DAQP_KEYS <= set(doc["qp"])
    assert STRESS_KEYS <= set(doc["qp_stress"])
    for key in ("daqp_ms_median", "ratio_rnn_daqp"):
        assert positive(doc["qp"][key]) and positive(doc["qp_stress"][key]), key
    e = doc["e4_2"]
    assert positive(e["wall_ratio_fast_reference"]) and positive(e["cpu_s"])
    assert positive(e["reference"]["wall_s"]) and positive(e["reference"]["cpu_s"])
    assert isinstance(doc["machine"]["loaded"], bool)
    assert all("cpu_median_ms" in r for r in doc["controller"])
    assert "Compiled fast path" in format_tables(doc)


def test_scale_block(bench):
    s = bench[0]["scale"]
    assert s["runs"] == TINY.scale_runs and s["steps"] == TINY.scale_steps
    assert [(r["executor"], r["workers"]) for r in s["rows"]] == [
        ("inline", 1), ("processes", 1), ("processes", 2)]
    for r in s["rows"]:
        for key in ("runs_per_s", "wall_s", "cpu_s", "startup_s", "speedup"):
            assert positive(r[key]), (key, r[key])
    assert positive(s["overhead"]["processes"]["overhead_s_per_run"])
    assert "Throughput of auvftc run" in format_tables(bench[0])


def test_printed_tables(bench):
    text = format_tables(bench[0])
    for marker in ("Table 3.5", "Table 3.7", "Table 4.11", "[91.2]", "[15.2-16.7]",
                   "Targets"):
        assert marker in text


def test_never_overwrites(bench, tmp_path):
    _, out, fmus, _ = bench
    with pytest.raises(ConfigError, match="--force"):
        run_bench(out, config=TINY, fmus=fmus, log=lambda m: None)
    assert (out / "bench.json").is_file()


def test_config_and_cli():
    with pytest.raises(ConfigError):
        BenchConfig(steps=0)
    with pytest.raises(ConfigError):
        BenchConfig(controllers=(("mpc-rnn", "quadprog"),))
    quick = BenchConfig.preset(quick=True)
    assert quick.quick and set(quick.grid()) < set(BenchConfig.preset().grid())
    assert all(Nu <= N for N, Nu in BenchConfig.preset().grid())
    from auvftc.cli import build_parser
    args = build_parser().parse_args(["bench", "--quick", "--out", "x", "--force"])
    assert args.quick and args.out == "x" and args.force and args.func.__name__ == "_cmd_bench"


def test_standalone_family(bench):
    """The standalone family of the bench run (on the session's FMUs): a step_us row per
    unit of STANDALONE_UNITS (C beside Python, wall and CPU, the ratio), and the
    callgrind instruction counts, or the note that says why there are none."""
    import shutil
    from auvftc.standalone import STANDALONE_UNITS
    units = list(STANDALONE_UNITS)
    full, _, _, messages = bench
    doc = full["standalone"]
    json.dumps(doc, allow_nan=False)                  # strict JSON, as bench.json
    assert doc["units"] == units and doc["steps"] >= 20
    assert [r["unit"] for r in doc["step_us"]] == units
    for r in doc["step_us"]:
        for key in ("standalone_wall_us", "standalone_cpu_us", "python_wall_us",
                    "python_cpu_us", "ratio_wall", "ratio_cpu"):
            assert positive(r[key]), (r["unit"], key, r[key])
        assert r["ratio_wall"] == pytest.approx(r["python_wall_us"] / r["standalone_wall_us"])
        assert r["ratio_cpu"] == pytest.approx(r["python_cpu_us"] / r["standalone_cpu_us"])
        assert r["standalone_wall_p95_us"] >= r["standalone_wall_us"]
    c = doc["controller_e4_2"]                  # MPCRNN on the E4.2 stream
    assert c["steps"] >= 20 and positive(c["standalone_wall_us"]) and \
        positive(c["python_wall_us"])
    assert c["ratio_wall"] == pytest.approx(c["python_wall_us"] / c["standalone_wall_us"])
    e = doc["e4_2"]                             # the same E4.2 run on both kinds of FMU
    assert e["python"]["steps"] == e["standalone"]["steps"] == TINY.e4_2_steps
    assert doc["e4_2_wall_ratio"] == pytest.approx(e["standalone"]["wall_s"] /
                                                   e["python"]["wall_s"])
    assert doc["e4_2_cpu_ratio"] == pytest.approx(e["standalone"]["cpu_s"] /
                                                  e["python"]["cpu_s"])
    if shutil.which("valgrind") is None:
        assert doc["instructions_per_step"] == [] and "valgrind" in doc["instructions_note"]
        return
    assert doc["instructions_note"] is None
    assert [r["unit"] for r in doc["instructions_per_step"]] == units
    for r in doc["instructions_per_step"]:
        # N steps cost more than 0 steps; per step at least a few hundred instructions
        # (setReal, doStep and getReal of the smallest unit), and the division is right
        assert r["instructions_n_steps"] > r["instructions_0_steps"] > 0
        assert r["instructions_per_step"] == pytest.approx(
            (r["instructions_n_steps"] - r["instructions_0_steps"]) / r["steps"])
        assert r["instructions_per_step"] > 300, r
    by_unit = {r["unit"]: r["instructions_per_step"] for r in doc["instructions_per_step"]}
    # the plant integrates 20 RK4 substeps per step; the actuator block maps 3 numbers
    assert by_unit["AUVPlant"] > 5 * by_unit["ActuatorFaults"]
    assert any("instructions per step" in m for m in messages)


def test_linearisation_study_keys(bench):
    """``controllers``: MPC-NPLT / MPC-NPLPT against NMPC and MPC-NPL (the ratios are
    reported against their targets, never asserted: three samples here)."""
    doc = bench[0]
    c = doc["controllers"]
    assert (c["N"], c["Nu"]) == (40, 5)
    assert set(c["nplt_rows"]) == {"nmpc", "mpc-rnn/point", "mpc-rnn/trajectory",
                                   "mpc-rnn/trajectory_repeated"}
    for row in c["nplt_rows"].values():
        assert row["steps"] == 3 and positive(row["cpu_ms_median"]) and len(row["mse"]) == 3
    rows = c["nplt_rows"]
    assert c["nplt_ratio_cost"] == pytest.approx(
        rows["mpc-rnn/trajectory_repeated"]["control_cost"] / rows["nmpc"]["control_cost"])
    assert c["nplt_ratio_time"] == pytest.approx(
        rows["mpc-rnn/trajectory_repeated"]["cpu_ms_median"]
        / rows["mpc-rnn/point"]["cpu_ms_median"])
    names = {t["name"] for t in doc["targets"]}
    assert any(n.startswith("MPC-NPLPT / NMPC control cost") for n in names)
