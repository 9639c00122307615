"""Tier 3: the status shim's park of freed instances (issue 17.7).

pythonfmu 0.7.0's fmi2Instantiate leaks about 1.1 KB of Python objects per call (14 objects) (its findClass
re-runs the slave script and keeps a list of each class's MRO with a repr and UTF-8 bytes per
entry). The shim resets a freed instance and parks it; the next fmi2Instantiate with the same
script, GUID, resource location and visibility is served from the park. These tests check that
a served instance is indistinguishable from a fresh one to the host, that pythonfmu really
constructs nothing then (its findClass compiles the slave script: the "compile" audit event),
that nothing crosses between different keys, that a served instance reports the status of a
fresh one (fmi2Terminated, fmi2LastSuccessfulTime), and that the process's Python objects stay
flat (resident memory over 10,000 cycles: benchmarks/faults.py and tests/integration/test_faults.py).

Each host runs in a fresh interpreter, as in test_shim_exit.py.
"""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PRELUDE = """
import collections, gc, json, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

logs = collections.defaultdict(list)      # instance name given to the logger -> messages
def make_logger(owner):
    def logger(component, instance, status, category, message):
        logs[owner].append((instance.decode(), status, message.decode()))
    return logger

compiles = [0]          # pythonfmu's findClass: Py_CompileString(source, <module name>); the shim's
def audit(event, args):  # own check compiles with the script's path as the file name
    if event == "compile" and os.sep not in os.fsdecode(args[1] or ""):
        compiles[0] += 1
sys.addaudithook(audit)

path = sys.argv[1]
md = read_model_description(path)
VR = {v.name: v.valueReference for v in md.modelVariables}
UNZIP = extract(path)

def instance(name, unzip=UNZIP, visible=False):
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \\
        fmi2CallbackFreeMemoryTYPE
    from fmpy import calloc, free
    from fmpy.logging import addLoggerProxy
    from ctypes import byref
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(make_logger(name))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))                 # fmpy's C proxy formats the message's varargs
    slave._keep = cb
    before = compiles[0]
    slave.instantiate(loggingOn=False, visible=visible, callbacks=cb)
    slave.constructed = compiles[0] > before      # pythonfmu's findClass compiled the script
    return slave
"""

FRESH_HOST = PRELUDE + """
a = instance("first")
a.setReal([VR["k_g"], VR["a"]], [1.5e5, 2.0])
a.setupExperiment(startTime=0.0); a.enterInitializationMode(); a.exitInitializationMode()
a.setReal([VR["foot_y"], VR["foot_vy"]], [-0.004, -0.5])
a.doStep(0.0, 1e-4)
state = a.getFMUstate()                   # not freed by the host: the park frees it
a.setReal([VR["foot_x"]], [float("nan")])
try:
    a.doStep(1e-4, 1e-4)
except Exception as exc:
    print("first errored:", type(exc).__name__)
a.freeInstance()
n_first = len(logs["first"])

b = instance("second")
out = {"first_constructed": a.constructed, "second_constructed": b.constructed,
       "k_g": b.getReal([VR["k_g"]])[0], "a": b.getReal([VR["a"]])[0],
       "status": b.getInteger([VR["status"]])[0], "message": b.getString([VR["message"]])[0].decode()}
b.setReal([VR["k_g"]], [3e5])              # a fixed parameter: allowed only before initialization
b.setupExperiment(startTime=0.0); b.enterInitializationMode(); b.exitInitializationMode()
b.setReal([VR["foot_y"], VR["foot_vy"]], [-0.004, -0.5])
b.doStep(0.0, 1e-4)
out["F_g"] = b.getReal([VR["F_g"]])[0]
out["E_plastic"] = b.getReal([VR["E_plastic"]])[0]
b.setReal([VR["foot_x"]], [float("nan")])
try:
    b.doStep(1e-4, 1e-4)
except Exception as exc:
    out["second_error"] = type(exc).__name__
out["second_logs"] = logs["second"]
out["first_logs_after_free"] = logs["first"][n_first:]
b.freeInstance()

c = instance("third", visible=True)        # another key: constructed afresh
out["visible_constructed"] = c.constructed
c.freeInstance()
unzip2 = extract(path)                      # another resource location: constructed afresh
d = instance("fourth", unzip=unzip2)
out["other_location_constructed"] = d.constructed
d.setReal([VR["k_g"]], [3e5])               # the same run as the second's, on a fresh instance
d.setupExperiment(startTime=0.0); d.enterInitializationMode(); d.exitInitializationMode()
d.setReal([VR["foot_y"], VR["foot_vy"]], [-0.004, -0.5])
d.doStep(0.0, 1e-4)
out["F_g_fresh"] = d.getReal([VR["F_g"]])[0]
d.freeInstance()
e1, e2 = instance("both1"), instance("both2")   # two live at once: one parked, one new
out["two_live_constructed"] = [e1.constructed, e2.constructed]
e1.freeInstance(); e2.freeInstance()
print("RESULT", json.dumps(out))
"""


def _host(script: str, *args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script), *map(str, args)], capture_output=True,
                          text=True, timeout=300, env=env, cwd=str(ROOT))


def _result(res):
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.split("RESULT", 1)[1])


def test_a_freed_instance_serves_the_next_as_a_fresh_one(fmu_dir):
    out = _result(_host(FRESH_HOST, fmu_dir / "terrain.fmu"))
    assert out["first_constructed"] and not out["second_constructed"], out   # served from the park
    # the first instance's parameters, error and FMU state are gone
    assert out["k_g"] == 4e5 and out["a"] == 0.0, out
    assert out["status"] == 0 and out["message"] == "", out
    # its own parameter took effect: the same step gives the force of a fresh instance
    assert out["F_g"] > 0 and out["F_g"] == out["F_g_fresh"], out
    # its error reached its own logger, under its own name; the freed instance's logger got nothing
    assert out["second_error"] == "FMICallException", out
    assert out["second_logs"] and all(name == "second" for name, _, _ in out["second_logs"]), out
    assert any("foot_x" in msg for _, _, msg in out["second_logs"]), out
    assert out["first_logs_after_free"] == [], out
    # nothing crosses keys, and a parked instance serves one instantiation only
    assert out["visible_constructed"] and out["other_location_constructed"], out
    assert sorted(out["two_live_constructed"]) == [False, True], out


SAME_AS_FRESH_HOST = PRELUDE + """
def run(slave, k_g):
    slave.setReal([VR["k_g"]], [k_g])
    slave.setupExperiment(startTime=0.0); slave.enterInitializationMode(); slave.exitInitializationMode()
    forces = []
    for i in range(200):                       # a press and a release: plastic memory is made
        y = -0.005 * (1 - abs(i - 100) / 100.0)
        slave.setReal([VR["foot_y"], VR["foot_vy"]], [y, -0.1 if i < 100 else 0.1])
        slave.doStep(i * 1e-4, 1e-4)
        forces.append(slave.getReal([VR["F_g"], VR["E_plastic"], VR["surface_y"]]))
    return forces

a = instance("a")
a.setReal([VR["a"]], [2.0])
first = run(a, 2e5)
a.freeInstance()
b = instance("b")                             # from the park
b.setReal([VR["a"]], [2.0])
second = run(b, 2e5)
print("RESULT", json.dumps({"same": first == second, "b_constructed": b.constructed,
                            "plastic": first[-1][1]}))
b.freeInstance()
"""


def test_a_parked_instance_repeats_a_run_bit_for_bit(fmu_dir):
    out = _result(_host(SAME_AS_FRESH_HOST, fmu_dir / "terrain.fmu"))
    assert not out["b_constructed"], out
    assert out["plastic"] > 0, out           # the run left permanent deformation in the first instance
    assert out["same"], out


FLAT_HOST = PRELUDE + """
name = md.coSimulation.modelIdentifier
def cycle(n):
    for _ in range(n):
        s = instance(name)
        s.setupExperiment(startTime=0.0); s.enterInitializationMode(); s.exitInitializationMode()
        s.doStep(0.0, 1e-4)
        s.terminate(); s.freeInstance()
cycle(50)
gc.collect()
b0, p0, c0 = sys.getallocatedblocks(), len(sys.path), compiles[0]
cycle(600)
gc.collect()
print("RESULT", json.dumps({"blocks": sys.getallocatedblocks() - b0, "path": len(sys.path) - p0,
                            "compiles": compiles[0] - c0}))
"""


def test_instantiate_and_free_cycles_leave_no_python_objects_behind(fmu_dir):
    """Without the park (pythonfmu alone) a plain fmpy host gains about 15 Python blocks, one
    compile of the slave script and one sys.path entry per cycle (600 cycles: +9000 blocks,
    +600 entries); with it, the block count moves by its noise only (-100 to +300 over 600
    cycles, and no more over 2400: +69 for the controller)."""
    for name in ("terrain", "robot", "controller"):
        out = _result(_host(FLAT_HOST, fmu_dir / ("%s.fmu" % name)))
        assert out["path"] == 0 and out["compiles"] == 0, (name, out)
        assert out["blocks"] < 1000, (name, out)   # noise up to about +300 (controller); the leak: +9000


STATUS_HOST = PRELUDE + """
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
out = {}
a = instance("falls")
# the leg starts at 0.5 rad and falls past 0.50001 rad under the full hip torque in the second
# step (gamma - gamma0 = tau t^2 / (2 m L^2): 5.6e-6 rad at 1e-4 s, 2.2e-5 rad at 2e-4 s)
a.setReal([VR["gamma0"], VR["gamma_fall"]], [0.5, 0.50001])
a.setupExperiment(startTime=0.0); a.enterInitializationMode(); a.exitInitializationMode()
a.setReal([VR["tau"]], [10.0])
a.doStep(0.0, 1e-4)
try:
    a.doStep(1e-4, 1e-4)
except Exception as exc:
    out["first"] = type(exc).__name__
out["first_terminated"] = a.getBooleanStatus(fmi2Terminated)
out["first_time"] = a.getRealStatus(fmi2LastSuccessfulTime)
a.freeInstance()
b = instance("next")
out["served"] = not b.constructed
out["next_terminated"] = b.getBooleanStatus(fmi2Terminated)
out["next_time"] = repr(b.getRealStatus(fmi2LastSuccessfulTime))
b.setupExperiment(startTime=0.0); b.enterInitializationMode(); b.exitInitializationMode()
b.doStep(0.0, 2e-4)
out["next_time_after"] = b.getRealStatus(fmi2LastSuccessfulTime)
b.reset()                                     # a host's own reset clears them too
out["after_reset"] = [b.getBooleanStatus(fmi2Terminated), repr(b.getRealStatus(fmi2LastSuccessfulTime))]
b.freeInstance()
print("RESULT", json.dumps(out))
"""


def test_a_served_instance_reports_the_status_of_a_fresh_one(fmu_dir):
    """pythonfmu keeps fmi2Terminated and fmi2LastSuccessfulTime in its C++ component and its
    fmi2Reset clears neither: a served (or host-reset) instance would say it had terminated,
    because the instance before it fell. The shim keeps them."""
    out = _result(_host(STATUS_HOST, fmu_dir / "robot.fmu"))
    assert out["first"] == "FMICallException", out           # fmpy raises on the discard
    assert out["first_terminated"], out
    assert out["first_time"] == 1e-4, out                    # the fall: the step from 1e-4 did not advance
    assert out["served"], out
    assert not out["next_terminated"] and out["next_time"] == "nan", out
    assert out["next_time_after"] == 2e-4, out
    assert not out["after_reset"][0] and out["after_reset"][1] == "nan", out
