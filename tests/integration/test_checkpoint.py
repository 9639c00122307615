"""Checkpoints: a run interrupted mid-stance and resumed in a new process writes files byte for
byte equal to the uninterrupted run's; bad checkpoint files give errors naming the field and
run nothing they hold; the master resumes from a snapshot (mock slaves)."""
import copy
import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.app import cli
from orchestrator.engine.master import Connection, Master
from orchestrator.engine.observers import Recorder
from orchestrator.runs import checkpoint, resume
from orchestrator.runs import execute as runs
from orchestrator.runs.checkpoint import CheckpointError
from orchestrator.runs.hops import HopsObserver
from orchestrator.runs.spec import load_scenario, parse_scenario, run_spec_data, run_spec_from_data
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parents[2]

# x-MP on soft ground with permanent deformation (a = 1): the terrain keeps a crater, the
# controller its estimates; 3 hops, every 4th step recorded
SOFT = """
name = "soft"
[run]
step = 2e-4
t_end = 1.5
max_hops = 3
decimation = 4
[robot]
max_substep = 4e-5
y0 = 0.33
vx0 = 0.8
[terrain]
k_g = 8e4
a = 1.0
[setpoints]
h_des = 0.32
vx_des = 0.8
[[setpoints.change]]
hop = 2
h_des = 0.33
[[runs]]
name = "xmp"
controller = { mode = 1 }
"""
FILES = ("xmp.csv", "hops.csv", "xmp.outcome.txt")


def mid_stance(phases):
    """The communication step in the middle of the second stance, from the controller's phase
    after each step of the uninterrupted run."""
    stances, k = [], 0
    while k < len(phases):
        if phases[k][1] == 1:
            j = k
            while j < len(phases) and phases[j][1] == 1:
                j += 1
            stances.append((k, j))
            k = j
        k += 1
    assert len(stances) >= 2, "the run has two stances"
    a, b = stances[1]
    assert b - a >= 3, "the stance spans several steps"
    return phases[(a + b) // 2][0]


class Interrupt(KeyboardInterrupt):
    pass


VARIABLE = SOFT.replace("step = 2e-4\n", "step = 2e-4\nstep_stance = 2e-3\nstep_flight = 1e-2\n")


@pytest.fixture(scope="module", params=["fixed", "variable"])
def runs_done(request, tmp_path_factory):
    """The uninterrupted run (A) and the same run interrupted right after its checkpoint at a
    step mid-stance (B), as Ctrl-C would have stopped it; at a fixed step and with the
    contact-adaptive variable step."""
    tmp = tmp_path_factory.mktemp("ckpt")
    path = tmp / "soft.toml"
    path.write_text(SOFT if request.param == "fixed" else VARIABLE)
    a, b = tmp / "A", tmp / "B"
    phases = []
    hops_after = HopsObserver.after_step

    def watch(self, master):
        hops_after(self, master)
        phases.append((master.step_index, master.values["controller"]["phase"]))

    HopsObserver.after_step = watch
    try:
        runs.run_scenario(load_scenario(str(path)), str(a), progress=False)
    finally:
        HopsObserver.after_step = hops_after
    k = mid_stance(phases)
    original = checkpoint.CheckpointWriter.after_step

    def after_step(self, master):
        original(self, master)
        if master.step_index == k:
            raise Interrupt()

    checkpoint.CheckpointWriter.after_step = after_step
    try:
        res = runs.run_scenario(load_scenario(str(path)), str(b), progress=False, checkpoint_every=k)
    finally:
        checkpoint.CheckpointWriter.after_step = original
    unfinished = json.loads((b / "checkpoint" / "xmp.json").read_text())
    unfinished.pop("sha256")
    return {"A": a, "B": b, "k": k, "result": res[0], "unfinished": unfinished, "kind": request.param}


def test_interrupted_run_keeps_what_it_had_and_a_checkpoint_mid_stance(runs_done):
    b, k, res = runs_done["B"], runs_done["k"], runs_done["result"]
    assert res.outcome.reason == "interrupted" and res.outcome.steps == k
    assert (b / "xmp.outcome.txt").read_text().startswith("interrupted")
    assert (b / "xmp.csv").stat().st_size > 0 and (b / "hops.csv").exists()
    data = checkpoint.load(str(b / "checkpoint" / "xmp.json"))
    assert data["finished"] is None and data["master"]["step_index"] == k
    if runs_done["kind"] == "fixed":
        assert data["master"]["t"] == pytest.approx(k * 2e-4, abs=1e-12)
    else:
        assert data["master"]["tick"] > k and "policy" in data["master"]["algorithm_state"]
    values = data["master"]["values"]
    assert values["controller"]["phase"] == 1 and values["terrain"]["F_g"] > 5.0, "saved mid-stance"
    assert values["controller"]["hop"] == 1
    assert json.loads(data["fmu_states"]["terrain"]["_terrain"])["instance"] is not None, "inside an impact"


def test_resumed_in_a_new_process_the_outputs_are_byte_identical(runs_done):
    a, b = runs_done["A"], runs_done["B"]
    proc = subprocess.run([sys.executable, "-m", "orchestrator.app.cli", "resume", str(b), "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in FILES:
        assert (b / name).read_bytes() == (a / name).read_bytes(), name
    data = checkpoint.load(str(b / "checkpoint" / "xmp.json"))
    assert data["finished"]["reason"] == "stop" and data["fmu_states"] is None
    assert "finished (stop)" in checkpoint.describe(str(b))


def test_resume_of_finished_runs_rewrites_the_same_files(runs_done, tmp_path):
    # the finished checkpoint alone (no run outputs) gives the uninterrupted run's files back
    src = runs_done["B"] / "checkpoint" / "xmp.json"
    if checkpoint.load(str(src))["finished"] is None:
        pytest.skip("needs the resumed run of the previous test")
    (tmp_path / "checkpoint").mkdir()
    (tmp_path / "checkpoint" / "xmp.json").write_bytes(src.read_bytes())
    results = resume.resume_dir(str(tmp_path), progress=False)
    assert [r.name for r in results] == ["xmp"]
    for name in FILES:
        assert (tmp_path / name).read_bytes() == (runs_done["A"] / name).read_bytes(), name


# --- bad files ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good(runs_done):
    """The checkpoint of the interrupted run, as written (unfinished, mid-stance)."""
    return runs_done["unfinished"]


def write(tmp_path, data, name="xmp.json"):
    """A checkpoint file of `data` with a valid checksum (as someone who recomputes it would
    write it: the field checks stand on their own), or the text as given."""
    folder = tmp_path / "checkpoint"
    folder.mkdir(exist_ok=True)
    path = folder / name
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_bytes(checkpoint.encode(data))
    return str(path)


def tampered(good, where, value):
    data = copy.deepcopy(good)
    node = data
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    return data


@pytest.mark.parametrize("where, value, words", [
    (("version",), 1, "version = 1"),
    (("format",), "pickle", "format = 'pickle'"),
    (("master", "t"), "0.5", "master.t = '0.5'"),
    (("master", "step_index"), 1.5, "master.step_index = 1.5"),
    (("master", "values", "robot", "x"), [1], "master.values.robot.x = [1]"),
    (("master", "algorithm"), "jacobi", "master.algorithm = 'jacobi'"),
    (("every",), 0, "every = 0"),
    (("spec", "run", "step"), "fast", "step = 'fast'"),
    (("spec", "terrain", "k_g"), True, "k_g = True"),
    (("observers", 0, "data", "rows", 3, 2), "x", "observers[0].data.rows[3][2] = 'x'"),
    (("observers", 1, "data", "rows", 1, "hop"), -1, "observers[1].data.rows[1].hop = -1"),
    (("fmu_states", "robot"), [], "fmu_states.robot = []"),
])
def test_tampered_fields_are_named(good, tmp_path, where, value, words):
    path = write(tmp_path, tampered(good, where, value))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(path)
    assert words in str(err.value) and path in str(err.value)


def test_truncated_missing_field_and_unknown_field(good, tmp_path):
    text = json.dumps(good)
    with pytest.raises(CheckpointError, match="not valid JSON"):
        checkpoint.load(write(tmp_path, text[: len(text) // 2]))
    data = copy.deepcopy(good)
    del data["master"]["values"]
    with pytest.raises(CheckpointError, match="master: missing field 'values'"):
        checkpoint.load(write(tmp_path, data))
    data = tampered(good, ("master", "evil"), 1)
    with pytest.raises(CheckpointError, match="master: unknown field 'evil'"):
        checkpoint.load(write(tmp_path, data))


class _Payload:
    """Unpickling this would create the marker file: a pickle-based loader would run it."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_pickle_or_code_in_strings_is_data_never_run(good, tmp_path):
    marker = tmp_path / "PWNED"
    path = tmp_path / "checkpoint" / "xmp.json"
    path.parent.mkdir()
    path.write_bytes(pickle.dumps(_Payload(str(marker))))
    with pytest.raises(CheckpointError, match="not (valid JSON|UTF-8)"):
        checkpoint.load(str(path))
    code = "__import__('os').system('touch %s')" % marker
    data = tampered(good, ("master", "values", "controller", "hop"), code)
    with pytest.raises(CheckpointError, match="must be a number"):
        checkpoint.load(write(tmp_path, data))
    assert cli.main(["resume", str(tmp_path)]) == 2
    assert not marker.exists()


def test_resume_errors_name_the_missing_run_and_a_bad_folder(good, tmp_path, capsys):
    assert cli.main(["resume", str(tmp_path)]) == 2
    assert "no checkpoint to resume" in capsys.readouterr().err
    write(tmp_path, tampered(good, ("runs",), ["xmp", "other"]))
    assert cli.main(["resume", str(tmp_path)]) == 2
    assert "no checkpoint of run other" in capsys.readouterr().err


@pytest.mark.parametrize("where, value, words", [
    (("fmu_states", "robot", "_robot", "z", 2), "evil", "fmu_states.robot._robot.z[2] = 'evil'"),
    (("fmu_states", "controller", "_controller", "__dict__"), {}, "fmu_states.controller._controller: unknown field"),
    (("fmu_states", "terrain", "k_g"), "8e4", "fmu_states.terrain.k_g = '8e4'"),
    (("master", "values", "robot", "stance"), 2, "master.values.robot.stance = 2"),
])
def test_fmu_states_are_checked_against_the_fresh_instances_before_loading(good, tmp_path, where, value, words):
    """Checked against the live slaves on resume: the run stops before its first step, with
    the field named as the outcome, and no byte of the bad state reaches an FMU."""
    path = write(tmp_path, tampered(good, where, value))
    data = checkpoint.load(path)
    spec = run_spec_from_data(data["spec"])
    res = run_cosim(spec, str(tmp_path), progress=False, plan=checkpoint.Plan(path, resume=path))
    assert res.outcome.reason == "exception" and res.outcome.steps == 0
    assert words in res.outcome.message


# --- the parts ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["fig7", "fig8", "open_loop", "fig5"])
def test_run_specs_round_trip_through_plain_data(name):
    for spec in load_scenario(str(ROOT / "scenarios" / ("%s.toml" % name))).runs:
        assert run_spec_from_data(json.loads(json.dumps(run_spec_data(spec)))) == spec


def test_checkpoints_need_the_cosim_engine(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SOFT)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--engine", "reference",
                     "--checkpoint-every", "10", "--quiet"]) == 2
    assert "does not use the cosim engine" in capsys.readouterr().err


class StateSlave:
    """A mock slave with a counter and FMU states as JSON bytes."""

    def __init__(self, y=0.0):
        self.values = {"y": y, "u": 0.0}
        self.names = ["y", "u"]
        self.steps = []

    def refs(self, names):
        return [self.names.index(n) for n in names]

    def enter_initialization(self, parameters, t0):
        pass

    def exit_initialization(self):
        pass

    def set_real(self, vrs, values):
        for vr, v in zip(vrs, values):
            self.values[self.names[vr]] = v

    def get_real(self, vrs):
        return [self.values[self.names[vr]] for vr in vrs]

    def do_step(self, t, h):
        self.steps.append(t)
        self.values["y"] = 0.5 * self.values["y"] + self.values["u"] + t
        return 0

    def get_state(self):
        return dict(self.values)

    def serialize(self, state):
        return json.dumps(state).encode()

    def deserialize(self, blob):
        return json.loads(blob)

    def set_state(self, state):
        self.values = dict(state)

    def free_state(self, state):
        pass

    def free(self):
        pass


class Policy:
    """A variable step with memory: 1, 3, 2, 1, 3, 2, ... ticks."""

    def __init__(self):
        self.count = 0

    def ticks(self, master):
        self.count += 1
        return (1, 3, 2)[(self.count - 1) % 3]

    def to_data(self):
        return {"count": self.count}

    def load_data(self, data):
        self.count = data["count"]


def test_master_resumes_from_a_snapshot_as_if_never_stopped():
    def master():
        a, b = StateSlave(1.0), StateSlave(2.0)
        conns = [Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")]
        return Master({"a": a, "b": b}, conns, ["a", "b"], outputs={"a": {"y": "Real"}, "b": {"y": "Real"}})

    h = 0.1
    whole, rec = master(), Recorder([("a", "y"), ("b", "y")])
    whole.run({}, 0.0, h, 40, observers=[rec], policy=Policy())
    first, rec1 = master(), Recorder([("a", "y"), ("b", "y")])
    saved = {}

    def keep(m):
        if m.step_index == 7:
            saved.update(master=json.loads(json.dumps(m.snapshot())), states=m.slave_states(),
                         rec=json.loads(json.dumps(rec1.to_data())))
        return m.step_index == 7

    first.run({}, 0.0, h, 40, observers=[rec1], stop=keep, policy=Policy())
    second, rec2 = master(), Recorder([("a", "y"), ("b", "y")])
    rec2.load_data(saved["rec"])

    def start(m):
        m.restore_slave_states(saved["states"])
        m.restore(saved["master"])

    out = second.run({}, 0.0, h, 40, observers=[rec2], start=start, policy=Policy())
    assert out.reason == "t_end" and out.steps == whole.step_index
    assert rec2.array().tolist() == rec.array().tolist()
    assert saved["master"]["tick"] == 1 + 3 + 2 + 1 + 3 + 2 + 1 and saved["master"]["algorithm_state"]["policy"] == {"count": 7}
    assert second.slaves["a"].steps[0] == saved["master"]["t"] == 13 * h, "continues at the saved t"
    # a saved time that is not t0 + tick h is refused, before any step
    saved["master"]["t"] = 0.75
    third = master()
    out = third.run({}, 0.0, h, 40, start=start, policy=Policy())
    assert out.reason == "exception" and "restored t = 0.75" in out.message
    assert third.slaves["a"].steps == []


def test_a_checkpoint_that_cannot_be_written_ends_the_run_as_an_outcome(tmp_path):
    """Checkpointing keeps the rule that a failed run still returns what it had."""
    (tmp_path / "file").write_text("not a folder")
    path = str(tmp_path / "file" / "xmp.json")
    spec = parse_scenario({"run": {"t_end": 0.05, "decimation": 10}, "controller": {"mode": 2}}).runs[0]
    res = run_cosim(spec, str(tmp_path), progress=False, plan=checkpoint.Plan(path, every=100))
    assert res.outcome.reason == "exception" and "file" in res.outcome.message
    assert len(res.samples) >= 1 and res.hops, "what was recorded is kept"
