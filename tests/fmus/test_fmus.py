"""Tier 3: the built FMUs in tmp_path, driven by fmpy through orchestrator.fmu.

Checks the public contract (shared/checks/check_contract.py and `fmpy validate`), that the
three FMUs run together in one process, instance independence, bit-for-bit FMU states (also
serialized into a fresh instance), reset, every invalid parameter, non-finite inputs, the
fallen robot, and a co-simulated ball drop against the monolithic Fig. 4 numbers.
"""
import math
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from controller.params import MODE_FIXED, ControllerParams
from controller.xmp import GaitController
from orchestrator.packaging import build
from orchestrator.reference import experiments
from orchestrator.engine.fmu import Fmu, FmuCallError
from orchestrator.reference.plants import RobotPlant
from orchestrator.reference.engine import ReferenceEngine, stop_after_hops
from robot_fmu import dynamics as rd
from robot_fmu.params import RobotParams
from terrain_fmu.params import TerrainParams

ROOT = Path(__file__).resolve().parents[2]
CONTRACT = ROOT.parent / "shared" / "checks" / "check_contract.py"
G = 9.81


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    loaded = {name: Fmu(fmu_dir / ("%s.fmu" % name)) for name in ("terrain", "robot", "controller")}
    yield loaded
    for f in loaded.values():
        f.cleanup()


def test_contract_check_passes(fmu_dir):
    if not CONTRACT.exists():
        if os.environ.get("CI"):
            pytest.fail("shared/checks/check_contract.py is missing beside the clone")
        pytest.skip("shared/checks not beside this clone")
    res = subprocess.run([sys.executable, str(CONTRACT), str(fmu_dir)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "all FMUs conform" in res.stdout


@pytest.mark.parametrize("name", ["terrain", "robot", "controller"])
def test_fmpy_validate_finds_no_problem(fmu_dir, name):
    assert validate_fmu(str(fmu_dir / ("%s.fmu" % name))) == []


def test_build_is_reproducible_and_fresh(fmu_dir, tmp_path):
    again = build.build_all(tmp_path)
    for path in again:
        assert path.read_bytes() == (fmu_dir / path.name).read_bytes()
    assert all(build.is_fresh(spec, tmp_path) for spec in build.SPECS)
    with zipfile.ZipFile(again[0]) as zf:
        names = zf.namelist()
    assert any(n.startswith("resources/terrain_fmu_k") for n in names), "kernels bundled under a unique name"
    assert "binaries/linux64/terrain.so" in names


@pytest.mark.parametrize("name", ["terrain", "robot", "controller"])
def test_bundled_modules_carry_checked_bytecode_of_their_source(fmu_dir, name):
    """Every module of the bundled packages has a checked-hash pyc for this Python (PEP 552:
    flags 0b11) whose hash is its source's, and whose code is the source's compiled."""
    import importlib.util
    import marshal

    tag = sys.implementation.cache_tag
    with zipfile.ZipFile(fmu_dir / ("%s.fmu" % name)) as zf:
        names = set(zf.namelist())
        sources = [n for n in names if n.endswith(".py") and n.count("/") >= 2]
        assert len(sources) >= 10
        for src in sources:
            folder, module = src.rsplit("/", 1)
            pyc = "%s/__pycache__/%s.%s.pyc" % (folder, module[:-3], tag)
            assert pyc in names, pyc
            data, source = zf.read(pyc), zf.read(src)
            assert data[:4] == importlib.util.MAGIC_NUMBER
            assert int.from_bytes(data[4:8], "little") == 0b11, "%s: not a checked-hash pyc" % pyc
            assert data[8:16] == importlib.util.source_hash(source)
            assert marshal.loads(data[16:]).co_code == compile(source, src, "exec", dont_inherit=True).co_code
        # the entry module is executed again from source at every instantiation: no pyc for it
        assert not [n for n in names if n.startswith("resources/__pycache__/")]


def test_bundled_bytecode_does_not_depend_on_the_builder(tmp_path):
    """The pycs are the same bytes whatever the building process's environment: its hash seed
    (set constants; Python 3.10 marshals them in hash order), its site (3.10 marks a string
    shared when something else holds it) and PYTHONOPTIMIZE (which would strip the asserts and
    docstrings from a pyc that every process loads)."""
    sources = {"resources/pkg/a.py": b'"""Doc."""\ndef f(x):\n    assert x, "no x"\n'
                                     b"    return x in {'alpha', 'beta', 'gamma', 'delta', 'self'}\n",
               "resources/pkg/b.py": b"def g():\n    return parseString, HTTPConnection, ArgumentParser\n"}
    (tmp_path / "sitecustomize.py").write_text("import json, email, http.client, xml.dom.minidom, argparse\n")
    script = "import pickle, sys; from orchestrator.packaging import build; " \
             "sys.stdout.buffer.write(pickle.dumps(build.bytecode(pickle.loads(sys.stdin.buffer.read()))))"
    runs = []
    for extra in ({"PYTHONHASHSEED": "1", "PYTHONOPTIMIZE": "2", "PYTHONPATH": str(tmp_path)},
                  {"PYTHONHASHSEED": "12345"}):
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONOPTIMIZE", "PYTHONPATH")}
        env.update(extra)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (extra.get("PYTHONPATH"), str(ROOT)) if p)
        res = subprocess.run([sys.executable, "-c", script], input=pickle.dumps(sources), capture_output=True,
                             env=env, cwd=str(ROOT))
        assert res.returncode == 0, res.stderr[-2000:]
        runs.append(pickle.loads(res.stdout))
    assert runs[0] == runs[1] == build.bytecode(sources)
    assert sorted(runs[0]) == ["resources/pkg/__pycache__/a.%s.pyc" % sys.implementation.cache_tag,
                               "resources/pkg/__pycache__/b.%s.pyc" % sys.implementation.cache_tag]
    import marshal
    code = marshal.loads(runs[0]["resources/pkg/__pycache__/a.%s.pyc" % sys.implementation.cache_tag][16:])
    assert code.co_consts[0] == "Doc.", "the docstring is kept"


def test_an_instantiation_compiles_no_bundled_module(fmu_dir, tmp_path):
    """With PYTHONDONTWRITEBYTECODE (as on the CI machine) and a fresh extraction, the three
    FMUs' modules load from their pycs: the import system compiles none of them from source
    (only the short entry modules)."""
    script = r'''
import importlib._bootstrap_external as bx, sys
compiled = []
inner = bx.SourceLoader.source_to_code
def spy(self, data, path, *a, **k):
    compiled.append(path)
    return inner(self, data, path, *a, **k)
bx.SourceLoader.source_to_code = spy
from orchestrator.engine.fmu import Fmu
fmus = [Fmu(sys.argv[1] + "/%s.fmu" % n) for n in ("terrain", "robot", "controller")]
slaves = [f.instance("i%d" % k) for k, f in enumerate(fmus)]
mine = [p for p in compiled if any(p.startswith(f.resources) for f in fmus)]
print("\n".join(mine))
for s in slaves:
    s.free()
for f in fmus:
    f.cleanup()
'''
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    res = subprocess.run([sys.executable, "-c", script, str(fmu_dir)], capture_output=True, text=True, env=env,
                         cwd=str(ROOT))
    assert res.returncode == 0, res.stderr[-2000:]
    compiled = [line for line in res.stdout.splitlines() if line.strip()]
    assert compiled, "the entry modules are compiled from source: the spy saw nothing"
    assert all(os.path.dirname(p).endswith("resources") for p in compiled), compiled


def test_bundled_module_names_are_unique_per_fmu(fmu_dir):
    tops = []
    for spec in build.SPECS:
        with zipfile.ZipFile(fmu_dir / ("%s.fmu" % spec.identifier)) as zf:
            tops.append({n.split("/")[1] for n in zf.namelist() if n.startswith("resources/") and n.count("/") >= 2}
                        - {"pythonfmu"})
    assert not (tops[0] & tops[1]) and not (tops[0] & tops[2]) and not (tops[1] & tops[2])


# --- a tiny Gauss-Seidel loop over the three FMUs -------------------------------------------
ROBOT_OUT = ("x", "y", "vx", "vy", "foot_x", "foot_y", "foot_vx", "foot_vy", "gamma", "gamma_dot", "l", "l_dot")
SENSORS = ("y", "vx", "vy", "gamma", "gamma_dot", "l", "l_dot", "foot_y", "foot_vx", "foot_vy")


def run_three(fmus, h, n_steps, robot_params=None, terrain_params=None, ctrl_params=None, tag=""):
    robot = fmus["robot"].instance("robot" + tag)
    terrain = fmus["terrain"].instance("terrain" + tag)
    ctrl = fmus["controller"].instance("controller" + tag)
    try:
        robot.initialize(robot_params or {})
        terrain.initialize(terrain_params or {})
        ctrl.initialize(ctrl_params or {"mode": 2})
        r_out = robot.refs(ROBOT_OUT)
        r_in = robot.refs(("tau", "F_g", "dF_dy", "dF_dvy"))
        t_in, t_out = terrain.refs(("foot_x", "foot_y", "foot_vy")), terrain.refs(("F_g", "dF_dy", "dF_dvy"))
        c_in, c_out = ctrl.refs(SENSORS + ("F_g",)), ctrl.refs(("tau",))
        ro = dict(zip(ROBOT_OUT, robot.get_real(r_out)))
        terrain.set_real(t_in, [ro["foot_x"], ro["foot_y"], ro["foot_vy"]])
        tout = terrain.get_real(t_out)
        ctrl.set_real(c_in, [ro[n] for n in SENSORS] + [tout[0]])
        tau = ctrl.get_real(c_out)[0]
        rows = []
        for k in range(n_steps):
            t = k * h
            robot.set_real(r_in, [tau] + tout)
            assert robot.do_step(t, h) == 0, robot.errors()
            ro = dict(zip(ROBOT_OUT, robot.get_real(r_out)))
            terrain.set_real(t_in, [ro["foot_x"], ro["foot_y"], ro["foot_vy"]])
            assert terrain.do_step(t, h) == 0, terrain.errors()
            tout = terrain.get_real(t_out)
            ctrl.set_real(c_in, [ro[n] for n in SENSORS] + [tout[0]])
            assert ctrl.do_step(t, h) == 0, ctrl.errors()
            tau = ctrl.get_real(c_out)[0]
            rows.append([t + h, ro["y"], ro["vx"], ro["foot_y"], tout[0], tau])
        return np.array(rows)
    finally:
        for s in (robot, terrain, ctrl):
            s.free()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the kernels ship for linux64")
def test_robot_and_controller_run_compiled_kernels_with_the_same_numbers(fmus, fmu_dir):
    """The robot FMU ships its compiled substeps for linux64 and the controller its stance
    prediction (the terrain none); they run by default (kernel_used = 1) and in Python with
    compiled_kernel = 0: the same run either way, bit for bit (the MP controller, predicting)."""
    for name in ("terrain", "robot", "controller"):
        with zipfile.ZipFile(fmu_dir / ("%s.fmu" % name)) as zf:
            kernels = [n for n in zf.namelist() if n.startswith("binaries/linux64/") and "_kernel" in n]
        assert kernels == ([] if name == "terrain" else ["binaries/linux64/%s_kernel.so" % name])
    runs = {}
    for flag in (1, 0):
        for name in ("robot", "controller"):
            s = fmus[name].instance("kernel%d" % flag)
            try:
                s.initialize({"compiled_kernel": flag, **({"mode": 0} if name == "controller" else {})})
                assert s.get_values(["kernel_used"])["kernel_used"] == flag
            finally:
                s.free()
        runs[flag] = run_three(fmus, 2e-3, 1000, robot_params={"vx0": 0.8, "compiled_kernel": flag},
                               ctrl_params={"mode": 0, "compiled_kernel": flag}, tag=str(flag))
    assert runs[1][:, 4].max() > 50.0 and np.array_equal(runs[0], runs[1])


def test_three_fmus_run_together_and_track_the_reference(fmus):
    """Open-loop running on deformable ground: the first apex after touchdown matches the
    monolithic reference within 0.2 mm (Jacobian coupling at 1e-4 s)."""
    gamma_td = math.radians(6)
    rows = run_three(fmus, 1e-4, 3000, robot_params={"vx0": 1.0}, terrain_params={"a": 0.5},
                     ctrl_params={"mode": 2, "gamma_td_fixed": gamma_td, "tau_s_fixed": -0.5})
    assert np.all(np.isfinite(rows))
    assert rows[:, 4].max() > 50.0, "the foot touched the ground"
    p = RobotParams()
    ref = ReferenceEngine(RobotPlant(p), TerrainParams(a=0.5),
                          GaitController(ControllerParams(mode=MODE_FIXED, gamma_td_fixed=gamma_td, tau_s_fixed=-0.5))
                          ).run(rd.apex_state(0, 0.32, 1.0, 0, p), 1.0, stop=stop_after_hops(1))
    apex_ref = ref.apexes[0]
    vy_sign = np.sign(np.diff(rows[:, 1]))
    k = next(i for i in range(1, len(vy_sign)) if rows[i, 0] > 0.1 and vy_sign[i - 1] > 0 >= vy_sign[i])
    assert rows[k, 1] == pytest.approx(apex_ref["y"], abs=2e-4)
    assert rows[k, 2] == pytest.approx(apex_ref["vx"], abs=2e-3)


def test_two_terrain_instances_are_independent(fmus):
    a, b = fmus["terrain"].instance("A"), fmus["terrain"].instance("B")
    try:
        a.initialize({"k_g": 8e4, "a": 1.0})
        b.initialize({"k_g": 8e4, "a": 1.0})
        ins, outs = a.refs(("foot_x", "foot_y", "foot_vy")), a.refs(("F_g", "surface_y"))
        path = [(0.0, 0.001 - 1e-4 * k, -1.0) for k in range(40)] + [(0.0, -0.003 + 1e-4 * k, 1.0) for k in range(60)]
        alone = []
        for k, u in enumerate(path):
            a.set_real(ins, list(u))
            a.do_step(k * 1e-4, 1e-4)
            b.set_real(ins, [0.5, 0.2, 0.0])   # B stays in the air
            b.do_step(k * 1e-4, 1e-4)
            alone.append(a.get_real(outs))
        assert b.get_values(["F_g", "impact_index", "surface_y"]) == {"F_g": 0.0, "impact_index": 0, "surface_y": 0.0}
        assert a.get_values(["surface_y"])["surface_y"] < 0.0
    finally:
        a.free()
        b.free()


def drive_terrain(slave, h, n, start=0):
    """Scripted ball against the terrain: returns the outputs per step."""
    ins, outs = slave.refs(("foot_x", "foot_y", "foot_vy")), slave.refs(("F_g", "E_damping", "E_plastic", "surface_y"))
    rows = []
    for k in range(start, start + n):
        t = k * h
        y = 0.001 - 1.0 * t + 50.0 * t * t     # 4 mm deep at t = 10 ms, out again by 20 ms
        slave.set_real(ins, [0.0, y, -1.0 + 100.0 * t])
        assert slave.do_step(t, h) == 0
        rows.append(slave.get_real(outs))
    return rows


def test_terrain_state_mid_impact_restores_bit_for_bit(fmus):
    s = fmus["terrain"].instance("S")
    fresh = fmus["terrain"].instance("F")
    try:
        params = {"k_g": 8e4, "a": 1.0}
        s.initialize(params)
        drive_terrain(s, 1e-4, 15)            # into the ground, mid-compression
        state = s.get_state()
        blob = s.serialize(state)
        first = drive_terrain(s, 1e-4, 200, start=15)   # through max compression and beyond
        s.set_state(state)
        again = drive_terrain(s, 1e-4, 200, start=15)
        assert again == first
        fresh.initialize(params)
        fresh.set_state(fresh.deserialize(blob))
        assert drive_terrain(fresh, 1e-4, 200, start=15) == first
        assert any(r[3] < 0 for r in first), "a crater was made after the snapshot"
        s.free_state(state)
    finally:
        s.free()
        fresh.free()


def test_robot_and_controller_state_restore_bit_for_bit(fmus):
    kw = dict(robot_params={"vx0": 1.0}, terrain_params={"a": 0.5},
              ctrl_params={"mode": 2, "gamma_td_fixed": 0.1, "tau_s_fixed": -0.5})
    robot, ctrl = fmus["robot"].instance("R"), fmus["controller"].instance("C")
    try:
        robot.initialize({"vx0": 1.0})
        ctrl.initialize(kw["ctrl_params"])
        r_in, r_out = robot.refs(("tau", "F_g")), robot.refs(ROBOT_OUT)
        c_in, c_out = ctrl.refs(SENSORS + ("F_g",)), ctrl.refs(("tau", "gamma_td"))

        def go(n, start, F):
            out = []
            for k in range(start, start + n):
                robot.set_real(r_in, [1.0, F(k)])
                robot.do_step(k * 1e-4, 1e-4)
                ro = dict(zip(ROBOT_OUT, robot.get_real(r_out)))
                ctrl.set_real(c_in, [ro[n] for n in SENSORS] + [F(k)])
                ctrl.do_step(k * 1e-4, 1e-4)
                out.append(robot.get_real(r_out) + ctrl.get_real(c_out))
            return out

        F = lambda k: 60.0 if 100 <= k < 400 else 0.0   # a stance-like force pulse
        go(200, 0, F)                                    # mid "stance", foot held
        assert robot.get_values(["stance"])["stance"]
        rs, cs = robot.get_state(), ctrl.get_state()
        rb, cb = robot.serialize(rs), ctrl.serialize(cs)
        first = go(400, 200, F)
        robot.set_state(rs)
        ctrl.set_state(cs)
        assert go(400, 200, F) == first
        robot.set_state(robot.deserialize(rb))
        ctrl.set_state(ctrl.deserialize(cb))
        assert go(400, 200, F) == first
    finally:
        robot.free()
        ctrl.free()


def test_reset_restores_the_initial_state(fmus):
    s = fmus["terrain"].instance("reset")
    try:
        s.initialize({"k_g": 8e4, "a": 1.0})
        first = drive_terrain(s, 1e-4, 100)
        s.reset()
        s.initialize({"k_g": 8e4, "a": 1.0})
        assert s.get_values(["F_g", "impact_index", "E_damping"]) == {"F_g": 0.0, "impact_index": 0, "E_damping": 0.0}
        assert drive_terrain(s, 1e-4, 100) == first
    finally:
        s.free()


INVALID = [
    ("terrain", "k_g", -1.0), ("terrain", "k_g", 0.0), ("terrain", "k_g", math.nan), ("terrain", "k_g", math.inf),
    ("terrain", "c_a", -0.1), ("terrain", "n", 0.0), ("terrain", "n", -1.5), ("terrain", "a", -0.5),
    ("terrain", "beta", -1.0), ("terrain", "ye_rule", 2), ("terrain", "footprint", 0.0),
    ("terrain", "memory_capacity", 0), ("terrain", "lambda_c_fixed", 0.5),
    ("robot", "M", 0.0), ("robot", "m", -0.1), ("robot", "L", math.nan), ("robot", "k", -1.0), ("robot", "b", -3.0),
    ("robot", "g", math.inf), ("robot", "tau_max", 0.0), ("robot", "F_stick", -5.0), ("robot", "y0", math.nan),
    ("robot", "max_substep", 0.0), ("robot", "y0", 0.05), ("robot", "compiled_kernel", 2),
    ("controller", "mode", 7), ("controller", "kp", 0.0), ("controller", "kd", -1.0), ("controller", "F_contact", 0.0),
    ("controller", "gamma_max", -0.1), ("controller", "tau_max", math.nan), ("controller", "M", 0.0),
    ("controller", "k", -1.0), ("controller", "b", -1.0), ("controller", "ident", 2), ("controller", "compiled_kernel", 2),
]


@pytest.mark.parametrize("fmu, name, value", INVALID)
def test_invalid_parameter_gives_fmi2error_naming_it(fmus, fmu, name, value):
    s = fmus[fmu].instance("bad")
    try:
        params = {"mode": 2} if fmu == "controller" and name != "mode" else {}
        params[name] = value
        if name == "lambda_c_fixed":
            params["lambda_r_fixed"] = 2.0
        with pytest.raises(FmuCallError) as err:
            s.initialize(params)
        assert err.value.status == 3, "fmi2Error, not fatal or discard"
        text = " ".join(m.text for m in s.errors())
        assert name in text and repr(value).replace("'", "") in text.replace("'", "")
        # the instance stays usable for diagnostics and a clean free
        assert s.do_step(0.0, 1e-3) == 3
    finally:
        s.free()


@pytest.mark.parametrize("profile, words", [
    ("/nonexistent/profile.toml", "no such file"),
    ("MALFORMED", "malformed TOML"),
    ("BADKEY", "unknown key"),
])
def test_bad_profile_file_gives_fmi2error(fmus, tmp_path, profile, words):
    if profile == "MALFORMED":
        profile = str(tmp_path / "bad.toml")
        Path(profile).write_text("[[segment]\nk_g = ")
    elif profile == "BADKEY":
        profile = str(tmp_path / "key.toml")
        Path(profile).write_text("[[segment]]\nk_gg = 3.0\n")
    s = fmus["terrain"].instance("prof")
    try:
        with pytest.raises(FmuCallError) as err:
            s.initialize({"profile": profile})
        assert err.value.status == 3
        assert words in " ".join(m.text for m in s.errors())
    finally:
        s.free()


def test_profile_file_sets_material_by_region(fmus, tmp_path):
    prof = tmp_path / "regions.toml"
    prof.write_text('[[segment]]\nname = "stiff"\nx_end = 1.0\nk_g = 4e5\n\n[[segment]]\nname = "soft"\nk_g = 8e4\n')
    forces = []
    for x in (0.5, 1.5):
        s = fmus["terrain"].instance("regions")
        try:
            s.initialize({"profile": str(prof)})
            ins = s.refs(("foot_x", "foot_y", "foot_vy"))
            s.set_real(ins, [x, 0.001, -0.01])
            s.do_step(0.0, 1e-4)
            s.set_real(ins, [x, -0.001, -0.01])    # moving down: a contact may start
            s.do_step(1e-4, 1e-4)
            forces.append(s.get_values(["F_g"])["F_g"])
        finally:
            s.free()
    for F, k_g in zip(forces, (4e5, 8e4)):
        assert F == pytest.approx((k_g + 1.5 * 0.2 * k_g * 0.01) * 0.001 ** 1.5)


@pytest.mark.parametrize("fmu, name", [("terrain", "foot_y"), ("terrain", "foot_vy"), ("robot", "tau"),
                                       ("robot", "F_g"), ("controller", "F_g"), ("controller", "gamma")])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_input_gives_fmi2error_at_do_step(fmus, fmu, name, value):
    s = fmus[fmu].instance("nan")
    try:
        s.initialize({"mode": 2} if fmu == "controller" else {})
        s.set_values({name: value})
        assert s.do_step(0.0, 1e-3) == 3
        assert any(name in m.text and "must be finite" in m.text for m in s.errors())
    finally:
        s.free()


def test_fallen_robot_returns_discard_with_reason(fmus):
    s = fmus["robot"].instance("faller")
    try:
        s.initialize({"vx0": 0.0})
        statuses = [s.do_step(k * 1e-3, 1e-3) for k in range(400)]   # no ground force at all
        assert 2 in statuses and 3 not in statuses
        assert s.get_values(["fallen"])["fallen"]
        assert any("fell" in m.text and "body height" in m.text for m in s.messages)
        assert s.do_step(0.4, 1e-3) == 2   # stays fallen
    finally:
        s.free()


@pytest.mark.slow
@pytest.mark.parametrize("lambda_r", experiments.FIG4_LAMBDAS)
def test_cosimulated_ball_drop_matches_monolithic_fig4(fmus, lambda_r):
    """A scripted 1 kg ball (semi-implicit Euler at 1e-5 s) against terrain.fmu agrees with the
    monolithic Fig. 4 impact within 0.5 % in y_max, y_e and v_out."""
    ref = experiments.ball_drop(lambda_r)
    s = fmus["terrain"].instance("ball")
    try:
        s.initialize({"k_g": 8e4, "c_a": 0.2, "n": 1.5, "lambda_c_fixed": 1.0, "lambda_r_fixed": lambda_r})
        ins, outs = s.refs(("foot_x", "foot_y", "foot_vy")), s.refs(("F_g",))
        ints = s.refs(("phase",))
        h, y, v, F, y_min, touched = 1e-5, 1e-4, -math.sqrt(ref.v_in ** 2 - 2 * G * 1e-4), 0.0, 0.0, False
        for k in range(20000):
            v += (F - G) * h
            y += v * h
            s.set_real(ins, [0.0, y, v])
            assert s.do_step(k * h, h) == 0
            F = s.get_real(outs)[0]
            y_min = min(y_min, y)
            phase = s.slave.getInteger(ints)[0]
            touched = touched or phase >= 0
            if touched and phase == -1:
                break
        y_e = -s.get_values(["surface_y"])["surface_y"]
    finally:
        s.free()
    assert -y_min == pytest.approx(ref.y_max, rel=5e-3)
    if lambda_r > 1:
        assert y_e == pytest.approx(ref.y_e, rel=5e-3)
    else:
        assert y_e == 0.0 and ref.y_e == 0.0
    assert v == pytest.approx(ref.v_out, rel=5e-3)


def test_ensure_built_rebuilds_only_what_is_stale(tmp_path):
    build.build_all(tmp_path)
    stamps = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.fmu")}
    (tmp_path / "robot.fmu").write_bytes(b"not a zip")          # a stale or broken FMU
    logged = []
    build.ensure_built(tmp_path, log=logged.append)
    assert len(logged) == 1 and logged[0].startswith("building %s: its bytes changed" % (tmp_path / "robot.fmu"))
    assert (tmp_path / "terrain.fmu").stat().st_mtime_ns == stamps["terrain.fmu"]
    assert build.is_fresh(build.SPECS[1], tmp_path)


def test_ensure_built_checks_again_only_when_a_file_it_read_has_changed(tmp_path, monkeypatch):
    """ensure_built remembers a check that found the FMUs fresh (build._FRESH) and does not
    hash again while none of the files it read has changed: `hopper run`'s workers skip what
    their parent checked. A file changed since (a damaged FMU, its size the same) brings the
    full check back; a check of files changed within RACY_NS before it is not remembered."""
    build.build_all(tmp_path)
    checked = []
    inner = build.is_fresh
    monkeypatch.setattr(build, "is_fresh", lambda spec, *a, **k: (checked.append(spec.identifier), inner(spec, *a, **k))[1])
    build.ensure_built(tmp_path)
    build.ensure_built(tmp_path)
    assert len(checked) == 6   # just built: racy, checked each time
    monkeypatch.setattr(build, "RACY_NS", 0)
    build.ensure_built(tmp_path)
    assert len(checked) == 9
    assert build.ensure_built(tmp_path) == [tmp_path / ("%s.fmu" % s.identifier) for s in build.SPECS]
    assert len(checked) == 9   # remembered: not hashed again
    robot = tmp_path / "robot.fmu"
    data = bytearray(robot.read_bytes())
    data[len(data) // 2] ^= 0xFF
    robot.write_bytes(bytes(data))
    logged = []
    build.ensure_built(tmp_path, log=logged.append)
    assert len(checked) == 12
    assert len(logged) == 1 and logged[0].startswith("building %s: its bytes changed since it was built" % robot)
    assert build.is_fresh(build.SPECS[1], tmp_path)


def test_a_fresh_check_is_kept_for_the_next_process(tmp_path, monkeypatch):
    """ensure_built keeps its last check that found the FMUs fresh in the folder
    (build.FRESH_RECORD): a new process (here: the in-process memory emptied) does not hash
    again while every file keeps its stat signature; a file written since (the same bytes),
    a damaged record and a record of another Python bring the full check back."""
    import json

    build.build_all(tmp_path)
    monkeypatch.setattr(build, "RACY_NS", 0)
    checked = []
    inner = build.is_fresh
    monkeypatch.setattr(build, "is_fresh", lambda spec, *a, **k: (checked.append(spec.identifier), inner(spec, *a, **k))[1])

    def new_process():
        monkeypatch.setattr(build, "_FRESH", {})
        return build.ensure_built(tmp_path, log=lambda msg: pytest.fail("rebuilt: %s" % msg))

    record = tmp_path / build.FRESH_RECORD
    new_process()
    assert len(checked) == 3 and record.is_file()
    new_process()
    assert len(checked) == 3   # taken from the record
    sha = tmp_path / "robot.fmu.sha256"
    sha.write_bytes(sha.read_bytes())   # the same bytes, written again: its change time moves
    new_process()
    assert len(checked) == 6
    saved = json.loads(record.read_text())
    other = dict(saved, key=saved["key"][:-1] + ["/another/python"])
    for damage in ("{not json", '{"key": 1}', json.dumps(dict(saved, signature=3)), json.dumps(other)):
        record.write_text(damage)
        new_process()
    assert len(checked) == 18   # each: a full check, and the record written again
    assert json.loads(record.read_text()) == saved
    new_process()
    assert len(checked) == 18


def _build_robot_repeatedly(out_dir, times=15):
    for _ in range(times):
        build.build_fmu(build.SPECS[1], out_dir)
    return True


def test_concurrent_builds_into_one_folder_leave_whole_fmus(tmp_path):
    """Several processes building the same FMU at once (two `hopper run` after a source
    change) must not write into each other's temporary file: every build succeeds and the FMU
    comes out whole and identical to a lone build."""
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=4) as pool:
        assert all(pool.map(_build_robot_repeatedly, [str(tmp_path)] * 4))
    alone = tmp_path / "alone"
    build.build_fmu(build.SPECS[1], alone)
    assert (tmp_path / "robot.fmu").read_bytes() == (alone / "robot.fmu").read_bytes()
    assert validate_fmu(str(tmp_path / "robot.fmu")) == []
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
