"""Where a communication step goes: master overhead with three trivial FMUs, each of our
FMUs' set + doStep + get cost on its own, and the cost of one FMI get or set as the master
makes it (one batched call through fmpy, the status shim and pythonfmu into the shell: of one
Real output, of every Real output, of every Real input), side by side in one run, medians of
repeats.

    python benchmarks/bench_overhead.py [--steps 5000] [--repeat 5]
"""
import argparse
import os
import statistics
import tempfile
import time

from pythonfmu import FmuBuilder

from orchestrator.engine.fmu import Fmu
from orchestrator.engine.master import Connection, Master
from orchestrator.packaging import build

TRIVIAL = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class TrivialSlave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y = 0.0, 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        self.y = self.u + 1.0
        return True
'''


def time_master(fmus, connections, order, steps, h=1e-4):
    slaves = {name: fmu.instance(name) for name, fmu in fmus.items()}
    m = Master(slaves, connections, order)
    t0 = time.perf_counter()
    out = m.run({}, 0.0, h, steps)
    assert out.ok, out.describe()
    return (time.perf_counter() - t0) / steps


def time_alone(fmu, params, inputs, outputs, steps, h=1e-4):
    s = fmu.instance("alone")
    try:
        s.initialize(params)
        vin, vout = s.refs(list(inputs)), s.refs(outputs)
        values = list(inputs.values())
        t0 = time.perf_counter()
        for k in range(steps):
            s.set_real(vin, values)
            s.do_step(k * h, h)
            s.get_real(vout)
        return (time.perf_counter() - t0) / steps
    finally:
        s.free()


def crossing_cases(fmu, label, calls):
    """Timers of one batched get of one Real output, of all Real outputs, one set of all Real
    inputs (the master's own readers and writers), each per call."""
    s = fmu.instance("crossings_" + label, logging=False)
    s.initialize({})
    variables = fmu.md.modelVariables
    outs = [v.name for v in variables if v.causality == "output" and v.type == "Real"]
    ins = [v.name for v in variables if v.causality == "input" and v.type == "Real"]
    values = [float(v) for v in s.get_real(s.refs(ins))]
    write = s.real_writer(s.refs(ins))

    def per_call(fn):
        def timer():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            return (time.perf_counter() - t0) / calls
        return timer
    return s, {
        "%s: get 1 Real" % label: per_call(s.reader("Real", s.refs(outs[:1]))),
        "%s: get %d Reals" % (label, len(outs)): per_call(s.reader("Real", s.refs(outs))),
        "%s: set %d Reals" % (label, len(ins)): per_call(lambda: write(values)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    paths = dict(zip(("terrain", "robot", "controller"), build.ensure_built(log=lambda m: None)))
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "trivial_slave.py")
        with open(src, "w") as f:
            f.write(TRIVIAL)
        trivial = Fmu(FmuBuilder.build_FMU(src, dest=tmp))
        fmus = {name: Fmu(path) for name, path in paths.items()}
        three = {"a": trivial, "b": trivial, "c": trivial}
        chain = [Connection("a", "y", "b", "u"), Connection("b", "y", "c", "u"), Connection("c", "y", "a", "u")]
        cases = {
            "master, 3 trivial FMUs": lambda: time_master(three, chain, ["a", "b", "c"], args.steps),
            "terrain alone (in contact)": lambda: time_alone(
                fmus["terrain"], {"k_g": 8e4}, {"foot_x": 0.0, "foot_y": -0.002, "foot_vy": 0.0},
                ["F_g", "dF_dy", "dF_dvy"], args.steps),
            "robot alone (5 substeps)": lambda: time_alone(
                fmus["robot"], {"vx0": 0.0, "y0": 1.0}, {"tau": 0.0, "F_g": 0.0, "dF_dy": 0.0, "dF_dvy": 0.0},
                ["x", "y", "foot_y", "foot_vy"], min(args.steps, 2000)),
            "controller alone (x-MP, flight)": lambda: time_alone(
                fmus["controller"], {"mode": 1}, {"y": 0.5, "vx": 0.8, "vy": 0.1, "gamma": 0.0, "gamma_dot": 0.0,
                                                  "l": 0.3, "l_dot": 0.0, "foot_y": 0.2, "foot_vx": 0.8,
                                                  "foot_vy": 0.1, "F_g": 0.0},
                ["tau"], args.steps),
        }
        live = []
        for name in ("terrain", "robot", "controller"):
            slave, timers = crossing_cases(fmus[name], name, 10 * args.steps)
            live.append(slave)
            cases.update(timers)
        results = {name: [] for name in cases}
        for _ in range(args.repeat):
            for name, fn in cases.items():
                results[name].append(fn())
        print("per communication step (an FMI get or set: per call), median of %d:" % args.repeat)
        for name, vals in results.items():
            print("  %-34s %7.2f us" % (name, 1e6 * statistics.median(vals)))
        for slave in live:
            slave.free()


if __name__ == "__main__":
    main()
