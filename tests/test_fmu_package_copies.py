"""Two extracted copies of one FMU in one process share its private package; when the
copy that loaded it is freed and deleted, modules the other copy imports later (lazily,
e.g. the QP layer for an FMU state) come from the live copy."""

import subprocess
import sys
import textwrap

CHILD = """
import shutil, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu, root = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
def start(folder):
    d = extract(fmu, folder)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, instanceName=folder,
                  modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate(); s.setupExperiment(startTime=0)
    s.enterInitializationMode(); s.exitInitializationMode()
    return s, d
a, da = start(root + "/x")
b, db = start(root + "/y")
a.doStep(0.0, 0.2); a.terminate(); a.freeInstance()
shutil.rmtree(da)
alias = [n for n in sys.modules if n.startswith("auvftc_") and "." not in n]
assert not any(n.startswith(alias[0] + ".qp") for n in sys.modules), "qp already loaded"
b.doStep(0.0, 0.2)
state = b.getFMUstate()                      # imports the package's qp layer now
blob = b.serializeFMUstate(state)
b.freeFMUstate(state)
b.terminate(); b.freeInstance()
print(len(blob), sys.modules[alias[0] + ".qp"].__file__)
"""


def test_a_lazily_imported_module_comes_from_the_live_copy(fmu_dir, tmp_path):
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD),
                           str(fmu_dir / "AUVPlant.fmu"), str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    size, qp_file = proc.stdout.split()
    assert int(size) > 1000
    assert qp_file.startswith(str(tmp_path / "y" / "resources" / "auvftc" / "qp"))
