"""Tier 4 (without FMUs): the co-simulation master against mock slaves.

Checks the call order the master documents: time from an integer step counter, outputs after
doStep(t, h) stamped t + h, connections seeded from the initialized outputs, Gauss-Seidel
against Jacobi, failures reported with who/when/why, and every slave freed whatever happens.
"""
import pytest
from conftest import MockSlave

from orchestrator.engine.master import Connection, Master
from orchestrator.engine.observers import Recorder


def clock_law(s, t, h):
    s.values["time_out"] = t + h


def test_time_comes_from_a_step_counter_and_outputs_are_stamped_t_plus_h():
    clock = MockSlave("clock", {"time_out": 0.0}, clock_law)
    rec = Recorder([("clock", "time_out")], decimation=1)
    h = 0.1
    m = Master({"clock": clock}, [], ["clock"], outputs={"clock": {"time_out": "Real"}})
    out = m.run({}, 0.0, h, 1000, observers=[rec])
    assert out.reason == "t_end" and out.steps == 1000
    data = rec.array()
    assert data[-1, 0] == 1000 * h             # t0 + n h, not a sum of 1000 increments
    assert sum([h] * 1000) != 1000 * h         # (a sum would have drifted)
    # the clock reports t + h computed from the t it was given; the stamp is (n + 1) h
    assert all(row[0] == pytest.approx(row[1], rel=1e-12, abs=1e-12) for row in data[1:]), \
        "outputs read after doStep(t, h) belong to t + h"
    steps = [c for c in clock.calls if c[0] == "step"]
    assert steps[7] == ("step", 7 * h, h)


def test_connections_are_seeded_from_the_initialized_outputs():
    source = MockSlave("source", {"y": 5.0})
    sink = MockSlave("sink", {"u": 0.0})
    m = Master({"source": source, "sink": sink}, [Connection("source", "y", "sink", "u")], ["source", "sink"])
    m.run({}, 0.0, 0.1, 1)
    sets = [c for c in sink.calls if c[0] == "set"]
    assert sets[0] == ("set", (5.0,)), "the first input is the initialized output, not zero"


def counter_law(s, t, h):
    s.values["y"] = s.values["y"] + 1.0


def echo_law(s, t, h):
    s.values["seen"] = s.values["u"]


@pytest.mark.parametrize("algorithm, expected", [("gauss-seidel", [1.0, 2.0, 3.0]), ("jacobi", [0.0, 1.0, 2.0])])
def test_gauss_seidel_passes_this_steps_values_jacobi_the_previous_ones(algorithm, expected):
    a = MockSlave("a", {"y": 0.0}, counter_law)
    b = MockSlave("b", {"u": -1.0, "seen": -1.0}, echo_law)
    rec = Recorder([("b", "seen")])
    m = Master({"a": a, "b": b}, [Connection("a", "y", "b", "u")], ["a", "b"], algorithm=algorithm,
               outputs={"b": {"seen": "Real"}})
    m.run({}, 0.0, 1.0, 3, observers=[rec])
    assert list(rec.array()[1:, 1]) == expected


def test_a_failing_slave_stops_the_run_naming_who_when_and_why_and_all_are_freed():
    a = MockSlave("a", {"y": 0.0}, counter_law)
    b = MockSlave("b", {"u": 0.0, "seen": 0.0, "down": 1.0}, echo_law, fail_at=4, fail_status=2,
                  message="body too low")
    rec = Recorder([("b", "seen")])
    m = Master({"a": a, "b": b}, [Connection("a", "y", "b", "u")], ["a", "b"], outputs={"b": {"seen": "Real"}},
               terminal={"b": ("down", "fall")})
    out = m.run({}, 0.0, 0.5, 100, observers=[rec])
    assert out.reason == "fall" and out.who == "b" and out.status == 2
    assert out.t == pytest.approx(2.0) and out.steps == 4, "the step from t = 2.0 failed"
    assert "body too low" in out.message
    assert a.freed and b.freed
    assert len(rec.array()) == 5, "what was recorded before the failure is kept"
    err = MockSlave("c", {"y": 0.0}, fail_at=0, fail_status=3, message="input tau = nan: must be finite")
    out = Master({"c": err}, [], ["c"]).run({}, 0.0, 0.1, 10)
    assert out.reason == "fmu_error" and "tau = nan" in out.message and err.freed


def test_a_discard_is_terminal_only_when_the_slave_says_so_by_its_flag_not_by_its_log_text():
    """The robot's `fallen` output, not the word "fell" in a message, makes a discard a fall."""
    for down, expected in ((0.0, "fmu_error"), (1.0, "fall")):
        b = MockSlave("b", {"down": down}, fail_at=2, fail_status=2, message="robot fell over")
        out = Master({"b": b}, [], ["b"], terminal={"b": ("down", "fall")}).run({}, 0.0, 0.1, 10)
        assert out.reason == expected and out.steps == 2 and b.freed
    b = MockSlave("b", {"down": 1.0}, fail_at=0, fail_status=2, message="robot fell over")
    assert Master({"b": b}, [], ["b"]).run({}, 0.0, 0.1, 10).reason == "fmu_error", "no flag named: not terminal"


def test_an_exception_inside_the_loop_still_frees_every_slave():
    def boom(s, t, h):
        raise RuntimeError("bug in a law")
    a, b = MockSlave("a", {"y": 0.0}), MockSlave("b", {"y": 0.0}, boom)
    out = Master({"a": a, "b": b}, [], ["a", "b"]).run({}, 0.0, 0.1, 10)
    assert out.reason == "exception" and "bug in a law" in out.message
    assert a.freed and b.freed


def test_external_inputs_change_at_the_next_step_and_stop_predicate_ends_the_run():
    b = MockSlave("b", {"u": 0.0, "seen": 0.0}, echo_law)

    class Events:
        def before_step(self, master, n, t):
            if n == 2:
                master.set_external("b", "u", 7.0)

    rec = Recorder([("b", "seen")])
    m = Master({"b": b}, [], ["b"], outputs={"b": {"seen": "Real"}}, external_inputs={"b": {"u": 1.0}})
    out = m.run({}, 0.0, 1.0, 100, observers=[rec], events=Events(), stop=lambda mm: mm.step_index >= 5)
    assert out.reason == "stop" and out.steps == 5
    assert list(rec.array()[1:, 1]) == [1.0, 1.0, 7.0, 7.0, 7.0]
    with pytest.raises(KeyError):
        m.set_external("b", "nope", 1.0)


def test_recorder_decimates_but_keeps_the_last_sample():
    clock = MockSlave("clock", {"time_out": 0.0}, clock_law)
    rec = Recorder([("clock", "time_out")], decimation=4)
    Master({"clock": clock}, [], ["clock"], outputs={"clock": {"time_out": "Real"}}).run({}, 0.0, 1.0, 10,
                                                                                         observers=[rec])
    assert list(rec.array()[:, 0]) == [0.0, 4.0, 8.0, 10.0]


def test_unknown_algorithm_is_rejected():
    with pytest.raises(ValueError, match="algorithm"):
        Master({}, [], [], algorithm="newton")


def test_integer_connections_go_through_integer_calls():
    """A connection between Integer variables is read with get_integer and written with
    set_integer (the master reads each variable by its FMI type), beside Real ones in one
    input batch; the values arrive as they left."""

    class Typed(MockSlave):
        def __init__(self, *args, types=None, **kwargs):
            super().__init__(*args, **kwargs)
            self.types, self.int_reads = dict(types or {}), []

        def type_of(self, name):
            return self.types.get(name, "Real")

        def get_integer(self, vrs):
            self.int_reads.append(tuple(vrs))
            return [int(self.values[self.names[vr]]) for vr in vrs]

        def set_integer(self, vrs, values):
            assert all(isinstance(v, int) for v in values)
            self.calls.append(("set_integer", tuple(values)))
            for vr, v in zip(vrs, values):
                self.values[self.names[vr]] = v

    def src_law(s, t, h):
        s.values["form"] = int(round((t + h) / 0.1)) % 3
        s.values["x"] = t + h

    src = Typed("src", {"form": 0, "x": 0.0}, src_law, types={"form": "Integer"})
    seen = []
    dst = Typed("dst", {"form_in": 0, "x_in": 0.0}, lambda s, t, h: seen.append((s.values["form_in"], s.values["x_in"])),
                types={"form_in": "Integer"})
    Master({"src": src, "dst": dst}, [Connection("src", "form", "dst", "form_in"), Connection("src", "x", "dst", "x_in")],
           ["src", "dst"]).run({}, 0.0, 0.1, 4)
    assert [f for f, _ in seen] == [1, 2, 0, 1]
    assert [x for _, x in seen] == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert src.int_reads and all(len(r) == 1 for r in src.int_reads)
    assert ("set_integer", (2,)) in dst.calls


class IntegerMock(MockSlave):
    """A MockSlave whose variables named in `integers` are of type Integer."""

    def __init__(self, name, variables, integers, law=None):
        super().__init__(name, variables, law)
        self.integers = set(integers)

    def type_of(self, name):
        return "Integer" if name in self.integers else "Real"

    def set_integer(self, vrs, values):
        self.calls.append(("set_integer", tuple(values)))
        for vr, v in zip(vrs, values):
            self.values[self.names[vr]] = v

    get_state = serialize = free_state = lambda self, *a: b""
    deserialize = lambda self, data: data
    set_state = lambda self, state: self.calls.append(("set_state",))


def switch_law(s, t, h):   # the law's form switches at steps 3 and 6; y moves every step
    s.values["y"] = t
    s.values["form"] = 1 if t >= 3.0 else 0
    s.values["form"] = 2 if t >= 6.0 else s.values["form"]


def test_integer_inputs_are_set_when_they_change_and_again_after_a_state_is_set():
    """An FMU's input holds its value until set again: the master sets an Integer input only
    when it changed (the terrain's law switches a few times a hop; two FMI calls a step
    fewer), the Real ones every step, and all of them after the slaves' states were set from
    elsewhere (a checkpoint's)."""
    src = IntegerMock("src", {"y": 0.0, "form": 0}, {"form"}, switch_law)
    dst = IntegerMock("dst", {"u": 0.0, "law": 0}, {"law"}, lambda s, t, h: None)
    m = Master({"src": src, "dst": dst}, [Connection("src", "y", "dst", "u"), Connection("src", "form", "dst", "law")],
               ["src", "dst"])
    m.run({}, 0.0, 1.0, 9)
    sets = [c for c in dst.calls if c[0] in ("set", "set_integer")]
    # initialization, the seeding, then only the two switches
    assert [c[1] for c in sets if c[0] == "set_integer"] == [(0,), (0,), (1,), (2,)]
    assert len([c for c in sets if c[0] == "set"]) == 2 + 9     # the Real one every step
    assert dst.values["law"] == 2
    dst.calls.clear()
    m.restore_slave_states({"src": b"", "dst": b""})
    m._push("dst", m.values)
    assert ("set_integer", (2,)) in dst.calls                  # set again though unchanged
