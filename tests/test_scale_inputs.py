"""Every bad file or flag exits 2 with a message naming the key, and
writes nothing; seeds are unsigned 32-bit and never wrap; work is bounded; errors name
the unit that raised them."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from auvftc.cli import main
from auvftc.config import SEED_MAX, seed_to_fmi
from auvftc.experiments.experiment import run_fmu, run_in_process, run_specs
from auvftc.experiments.scenario import MAX_RUNS, MAX_STEPS, load_scenario
from scale_common import DUAL, EKF, write_scenario


def run_cli(args, capsys):
    code = main(args)
    io = capsys.readouterr()
    return code, io.err


@pytest.fixture
def fmus(fmu_dir, monkeypatch):
    found = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: found)
    return found


def _bad(tmp_path, capsys, args=(), **kw):
    """Run the CLI on a scenario; it must exit 2, write nothing; returns stderr."""
    path = write_scenario(tmp_path, **kw) if "text" not in kw else write_scenario(
        tmp_path, kw["text"])
    out = tmp_path / "out"
    code, err = run_cli(["run", str(path), "--out", str(out), "--mode", "in-process",
                         *args], capsys)
    assert code == 2, err
    assert not out.exists(), "nothing may be written"
    assert not list(tmp_path.glob(".out*"))
    return err


def test_non_utf8_scenario_file(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "Gödel"\n'.encode("latin-1"))
    code, err = run_cli(["run", str(path), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "not UTF-8" in err and "latin1.toml" in err, err


def test_plant_max_step_string(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra='[plant]\nmax_step = "fast"\n')
    assert "'plant.max_step' must be a number" in err, err


def test_plant_max_step_bounds_the_substeps(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra="[plant]\nmax_step = 1e-9\n")
    assert "'plant.max_step'" in err and "max_substeps" in err, err


def test_out_under_a_read_only_folder(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):          # root ignores permissions: refuse as the OS would
            real = os.mkdir

            def mkdir(path, *a, **k):
                if str(path).startswith(str(ro)):
                    raise PermissionError(13, "Permission denied", str(path))
                return real(path, *a, **k)
            monkeypatch.setattr(os, "mkdir", mkdir)
        path = write_scenario(tmp_path)
        code, err = run_cli(["run", str(path), "--out", str(ro / "res"), "--mode",
                             "in-process"], capsys)
        assert code == 2 and "'--out'" in err and "Permission denied" in err, err
    finally:
        ro.chmod(0o700)
    assert not (ro / "res").exists()


def test_out_under_a_file(tmp_path, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    path = write_scenario(tmp_path)
    code, err = run_cli(["run", str(path), "--out", str(blocker / "res"), "--mode",
                         "in-process"], capsys)
    assert code == 2 and "is a file" in err and "file.txt" in err, err
    assert blocker.read_text() == "x"


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_out_naming_a_file_is_refused_even_with_force(tmp_path, capsys, force):
    target = tmp_path / "results.txt"
    target.write_text("keep me")
    path = write_scenario(tmp_path)
    code, err = run_cli(["run", str(path), "--out", str(target), "--mode", "in-process",
                         *force], capsys)
    assert code == 2 and "is a file" in err, err
    assert target.read_text() == "keep me"


def test_seed_3000000000_is_valid_and_does_not_wrap(fmus, tmp_path):
    """3e9 is an unsigned 32-bit seed: the plant FMU (an fmi2Integer is signed) gets its
    32 bits and reads back 3000000000: the FMU run equals the in-process run with it."""
    path = write_scenario(tmp_path, seed=3_000_000_000, runs=1, T=1.0, variants=EKF)
    scn = load_scenario(path)
    assert scn.seed == 3_000_000_000
    assert seed_to_fmi(3_000_000_000) == 3_000_000_000 - 2 ** 32
    spec = run_specs(scn)[0]
    a, b = run_fmu(scn, spec, fmus), run_in_process(scn, spec)
    for col in ("plant.y.x", "plant.y.psi", "plant.eta.x"):
        assert np.array_equal(a[col], b[col]), col
    other = run_in_process(scn, dataclasses.replace(spec, seed=3_000_000_001))
    assert not np.array_equal(b["plant.y.x"], other["plant.y.x"])


@pytest.mark.parametrize("seed, runs", [(SEED_MAX + 1, 1), (SEED_MAX, 2)])
def test_seed_beyond_unsigned_32_bit(tmp_path, capsys, seed, runs):
    err = _bad(tmp_path, capsys, seed=seed, runs=runs)
    assert "'seed'" in err and str(SEED_MAX) in err, err


def test_runs_flag_beyond_the_files_cap(tmp_path, capsys):
    err = _bad(tmp_path, capsys, args=["--runs", "99999"])
    assert "'--runs'" in err and str(MAX_RUNS) in err, err


def test_T_is_bounded(tmp_path, capsys):
    err = _bad(tmp_path, capsys, T=1e12)
    assert "'T'" in err and "MAX_STEPS" in err and str(MAX_STEPS) in err, err


def test_sweep_excluding_every_pair(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra="[sweep]\nN = [1]\nNu = [5]\n")
    assert "'sweep'" in err and "no run" in err, err


def test_general_sweep_excluding_every_point(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra='[sweep]\n"controller_settings.N" = [3]\n'
                                       '"controller_settings.Nu" = [5]\n')
    assert "'sweep'" in err and "no run" in err, err


def test_sweep_of_a_missing_case(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra='[sweep]\n"faults.cases.G9[1]" = [0.5]\n')
    assert "faults.cases.G9[1]" in err, err


def test_sweep_value_out_of_range_names_the_point(tmp_path, capsys):
    err = _bad(tmp_path, capsys, extra='[sweep]\n"faults.cases.G[2]" = [0.5, 1.5]\n')
    assert "faults.cases.G[2] = 1.5" in err and "faults.cases.G" in err, err


def test_export_negative_seed(tmp_path, capsys):
    path = write_scenario(tmp_path)
    code, err = run_cli(["export", str(path), str(tmp_path / "exp"), "--format", "osp",
                         "--seed", "-1"], capsys)
    assert code == 2 and "'--seed'" in err, err
    assert not (tmp_path / "exp").exists()


def test_colliding_variant_folder_names(tmp_path, capsys):
    two = EKF.replace("MPC-RNN + EKF", "MPC (a)") + EKF.replace("MPC-RNN + EKF", "MPC a")
    err = _bad(tmp_path, capsys, variants=two)
    assert "'G | MPC (a)'" in err and "'G | MPC a'" in err and "same results file" in err


@pytest.mark.parametrize("args, needle", [(["--jobs", "0"], "'--jobs'"),
                                          (["--scheduler", "tcp://127.0.0.1:1"],
                                           "'--scheduler' needs '--executor dask'")])
def test_bad_flags(tmp_path, capsys, args, needle):
    err = _bad(tmp_path, capsys, args=args)
    assert needle in err, err


def test_errors_name_the_unit_that_raised_them(fmus, tmp_path, capsys):
    bad_obs = EKF.replace('controller = "MPCRNN"',
                          'controller = "MPCRNN"\nobserver_settings = { Q = [1e-3, 1e-3, '
                          '1e-3, 1e-4, 1e-4, -1e-4] }')
    path = write_scenario(tmp_path, variants=bad_obs, runs=1, T=0.4)
    out = tmp_path / "out"
    code, err = run_cli(["run", str(path), "--out", str(out)], capsys)
    assert code == 2 and "unit 'observer'" in err and "unit 'controller'" not in err, err
    assert not out.exists()
    path = write_scenario(tmp_path, variants=EKF, runs=1, T=0.4,
                          extra='[plant]\n"meas_std.x" = -1.0\n')
    code, err = run_cli(["run", str(path), "--out", str(out)], capsys)
    assert code == 2 and "unit 'plant'" in err and "unit 'controller'" not in err, err
    assert not out.exists()


def test_dual_variant_in_the_helper_is_valid(tmp_path):
    """(the helper's scenarios load: the checks above fail for the named reason only)"""
    assert len(run_specs(load_scenario(write_scenario(tmp_path, variants=EKF + DUAL)))) == 4
