"""The metadata a tool user reads (SPEC §10): every variable of every built
FMU has its own meaningful description and (Reals) a unit; an invalid parameter is
reported by the FMU variable that holds it, exactly as modelDescription.xml spells it
(never by a library-internal settings key such as 'mpc.N'); and the FMU Manipulation
Toolbox's ``fmutool -check`` finds nothing to report. fmpy's own validation is in
tests/test_conformance.py.
"""

import math
import re
import subprocess
import sys
from collections import Counter

import pytest

from auvftc.fmi.build import fmu_scripts
from auvftc.fmi.host import ERROR, FMUInstance

NAMES = [s.stem for s in fmu_scripts()]
#: the settings classes' ``section`` prefixes, which no FMU message may show
INTERNAL_KEY = re.compile(r"'(settings|mpc|nmpc|lmpc|kf|ekf|dual_ekf|observer)\.")


def words(text: str) -> set[str]:
    """Lowercase word set, punctuation ('_', '.', '[i]', ...) turned into spaces."""
    return set(re.sub(r"[^a-z0-9]+", " ", text.lower()).split())


@pytest.mark.parametrize("name", NAMES)
def test_every_variable_has_its_own_meaningful_description(fmu_path, name):
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path(name)))
    variables = md.modelVariables
    shared = {d: n for d, n in Counter(v.description for v in variables).items() if n > 1}
    assert not shared, f"{name}: descriptions shared by several variables: {shared}"
    for v in variables:
        assert v.description and v.description.strip(), f"{name}.{v.name}: no description"
        # only the name again ("drift sigma" for drift_sigma, "x0" for x0[1], ...)
        assert not words(v.description) <= words(v.name), (
            f"{name}.{v.name}: description {v.description!r} only repeats the name")
        # a template shared by several variables and prefixed with each name
        assert not v.description.startswith(f"{v.name}:"), (name, v.name, v.description)
        if v.type == "Real":
            assert v.unit, f"{name}.{v.name}: Real without a unit"


#: (FMU, bad parameters, the text naming the variable the message must contain)
BAD_PARAMETERS = [
    ("MPCRNN", {"N": 0}, "'N' must be in [1, 10000]"),
    ("MPCRNN", {"du_min[2]": 1.0}, "'du_min[2]' must be <= 0"),
    ("MPCRNN", {"reference.kind": "setpoint", "reference.point[1]": math.nan},
     "'reference.point[1]'"),
    ("MPCRNN", {"settings": "reference = {kind = 'spiral'}"},
     "'reference.kind' (in parameter 'settings') must be one of"),
    ("MPCRNN", {"settings": "N = 0"}, "'N' (in parameter 'settings') must be in"),
    ("NMPC", {"gtol": 2.0}, "'gtol' must be in"),
    ("LinearMPC", {"x0[3]": math.inf}, "'x0[3]' must be finite"),
    ("DualEKF", {"lambda_w": 1.5}, "'lambda_w' must be in"),
    ("DualEKF", {"R[2]": -1.0}, "'R[2]' must be positive definite"),
    ("DualEKF", {"pw_min": 2.0}, "'pw_max' must be in [2.0, inf]"),   # the other field
    ("DualEKF", {"settings": "fdi = {threshold = 2.0}"},
     "'fdi.threshold' (in parameter 'settings') must be in"),
    ("KalmanFilter", {"substeps": 0}, "'substeps' must be in"),
    ("AUVPlant", {"meas_std.x": -1.0}, "'meas_std.x'"),
    ("AUVPlant", {"x0.psi": math.nan}, "'x0.psi' must be finite"),
    ("AUVPlant", {"drift_sigma": -1.0}, "'drift_sigma' must be in"),
    ("AUVPlant", {"inline_model": True, "vehicle.M[2,3]": 300.0}, "'vehicle.M[1,1]'"),
    ("ActuatorFaults", {"fault[2].onset": -1.0}, "'fault[2].onset' must be in"),
    ("SensorFaults", {"fault.y.duration": 0.0}, "'fault.y.duration' must be in"),
    ("SensorFaults", {"fault.psi.type": "noise", "fault.psi.magnitude": 0.2},
     "'fault.psi.magnitude' must be in [1.0, inf]"),
    ("ActuatorFaults", {"fault[2].type": "lock", "fault[2].lock_value": 1e9},
     "'fault[2].lock_value' = 1000000000.0 is outside ['tau_min.Y', 'tau_max.Y']"),
]


@pytest.mark.parametrize("name, params, needle", BAD_PARAMETERS,
                         ids=[f"{n}-{','.join(p)}" for n, p, _ in BAD_PARAMETERS])
def test_bad_parameter_message_names_the_fmu_variable(fmu_path, name, params, needle):
    fmu = FMUInstance(fmu_path(name), "bad", logging_on=False)
    try:
        assert fmu.initialize(params) == ERROR
        messages = fmu.messages()
    finally:
        fmu.terminate()
    message = next((m for m in messages if m.startswith("invalid parameters")), None)
    assert message is not None, messages
    assert needle in message, message
    assert not INTERNAL_KEY.search(message), message
    # every key the message quotes is an FMU variable, spelt as in modelDescription.xml
    # (but a value after 'got', and a key of the String parameter 'settings')
    variables = set(fmu.variables)
    quoted = r"(?<!got )'([^'\s]+)'(?! \(in parameter 'settings'\))"
    for key in re.findall(quoted, message.removeprefix("invalid parameters: ")):
        assert key in variables, (key, message)


def test_fmutool_check_reports_nothing(fmu_dir):
    """``fmutool -input X.fmu -check`` (schema and FMI-2 semantic checks) on every FMU."""
    pytest.importorskip("fmu_manipulation_toolbox")
    run = "from fmu_manipulation_toolbox.cli.fmutool import fmutool; fmutool()"
    for name in NAMES:
        proc = subprocess.run([sys.executable, "-c", run, "-input",
                               str(fmu_dir / f"{name}.fmu"), "-check"],
                              capture_output=True, text=True, timeout=120, check=False)
        report = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"{name}: fmutool -check failed:\n{report}"
        assert "compliant with FMI-2.0" in report, report
        assert "No semantic error" in report, report
        assert not re.search(r"^(ERROR|WARNING|CRITICAL)", report, re.MULTILINE), report
