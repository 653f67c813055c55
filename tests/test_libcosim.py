"""The FMUs in a second, independent FMI importer: libcosim (Open Simulation Platform,
C++ on the FMI Library, through libcosimpy) loads each FMU and the three wired together, and the
results are compared with fmpy's (the orchestrator's) for the same inputs and steps.

Also: a bad parameter reaches libcosim as a failure without crashing the process, and
``python -m helixcosim.hostcheck`` finds the Python library a non-Python host must preload.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import libcosimpy  # noqa: F401,E402 - a declared test dependency: missing, the tests fail

from fmpy import read_model_description  # noqa: E402
from libcosimpy.CosimEnums import CosimVariableType  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

from helixcosim.cosim.master import run_scenario  # noqa: E402
from helixcosim.cosim.scenario import parse_scenario  # noqa: E402
from helixcosim.cosim.units import FmuUnit  # noqa: E402

log_output_level(CosimLogLevel.WARNING)  # libcosim logs every FMI call at its default level

H = 0.01            # communication step [s]
H_NS = 10_000_000   # the same in libcosim's integer nanoseconds
MAGNET = [f"magnet_{c}" for c in ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")]
STATES = ["x", "y", "z", "alpha", "beta", "gamma"]

# inputs held constant and parameters, per FMU, for the single-FMU comparisons
SINGLE = {
    # a magnet 75 mm above the robot, moment along x, spinning about y at 2 Hz
    "HelixPlant": ({"magnet_z": 0.075, "magnet_mx": 18.89, "magnet_wy": 2 * np.pi * 2.0},
                   {"eta1": 5.0, "position_mode": 1}),
    "RpmActuator": ({"robot_x": 1e-3, "robot_y": -2e-4, "robot_z": 0.0},
                    {"mode": 2, "f": 2.0, "p": 0.075, "moment": 18.89}),
    "Tracker": ({"x": 1e-3, "y": 2e-4, "z": -3e-4, "alpha": 0.3, "beta": 0.05, "gamma": -0.02},
                {"seed": 3}),
}


def _model(path: Path) -> dict:
    md = read_model_description(str(path))
    return {v.name: v for v in md.modelVariables}


def _real_outputs(path: Path) -> list[str]:
    return [n for n, v in _model(path).items() if v.causality == "output" and v.type == "Real"]


class LibcosimRun:
    """A libcosim execution on a fixed step, with a time-series observer; every variable is
    looked up by name from the FMU's model description."""

    def __init__(self, step_ns: int = H_NS):
        self.ex = CosimExecution.from_step_size(step_ns)
        self.obs = CosimObserver.create_time_series()
        assert self.ex.add_observer(self.obs)
        self.index: dict[str, int] = {}
        self.vars: dict[str, dict] = {}

    def add(self, name: str, path: Path, start: dict) -> int:
        idx = self.ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name=name))
        assert idx >= 0, f"libcosim could not load {path}"
        self.index[name], self.vars[name] = idx, _model(path)
        for k, v in start.items():
            var = self.vars[name][k]
            setter = {"Real": self.ex.real_initial_value, "Integer": self.ex.integer_initial_value,
                      "Boolean": self.ex.boolean_initial_value}[var.type]
            conv = {"Real": float, "Integer": int, "Boolean": bool}[var.type]
            assert setter(idx, var.valueReference, conv(v)), f"{name}.{k} = {v!r} refused"
        return idx

    def connect(self, src: str, dst: str) -> None:
        (su, sv), (du, dv) = src.split(".", 1), dst.split(".", 1)
        a, b = self.vars[su][sv], self.vars[du][dv]
        assert a.causality == "output" and b.causality == "input" and a.type == b.type == "Real"
        rc = self.ex.connect_real_variables(self.index[su], a.valueReference,
                                            self.index[du], b.valueReference)
        assert rc == 0, f"connect {src} -> {dst} failed"

    def observe(self, unit: str, names: list[str]) -> None:
        for n in names:
            self.obs.start_time_series(self.index[unit], self.vars[unit][n].valueReference,
                                       CosimVariableType.REAL)

    def step(self, n: int) -> None:
        assert self.ex.step(n), f"libcosim step failed: {self.ex.status()}"
        self.n = n

    def series(self, unit: str, names: list[str]) -> np.ndarray:
        """(n + 1, len(names)): the values after initialisation (step 0) and after each step."""
        cols = []
        for name in names:
            by_step: dict[int, float] = {}
            vr = self.vars[unit][name].valueReference
            for first in (0, 1):  # one read of n + 1 samples from step 0 stops one short
                _times, steps, values = self.obs.time_series_real_samples(self.index[unit], vr, first,
                                                                          self.n + 1)
                by_step.update(zip(steps, values))
            cols.append([by_step[k] for k in range(self.n + 1)])
        return np.array(cols, dtype=float).T


def _fmpy_single(path: Path, start: dict, names: list[str], n: int) -> np.ndarray:
    unit = FmuUnit(path, "fmpy")
    try:
        unit.initialize(start, 0.0)
        get = unit.getter(names)
        rows = [get()]
        for k in range(n):
            t0, t1 = k * H_NS / 1e9, (k + 1) * H_NS / 1e9  # libcosim's times: integer ns -> s,
            unit.do_step(t0, t1 - t0)                      # and the step as their difference
            rows.append(get())
    finally:
        unit.free()
    return np.array(rows, dtype=float)


def _worst_relative(a: np.ndarray, b: np.ndarray) -> float:
    """Largest column-wise |a - b| / max|b| (columns that stay 0 use an absolute scale of 1)."""
    scale = np.abs(b).max(axis=0)
    scale[scale == 0] = 1.0
    return float((np.abs(a - b).max(axis=0) / scale).max())


# ----------------------------------------------------------------------------- one FMU
@pytest.mark.parametrize("model", list(SINGLE))
def test_single_fmu_matches_fmpy(fmu_path, model):
    path = fmu_path(model)
    inputs, params = SINGLE[model]
    names = _real_outputs(path)
    n = 40
    lc = LibcosimRun()
    lc.add("u", path, {**params, **inputs})
    lc.observe("u", names)
    lc.step(n)
    got = lc.series("u", names)
    ref = _fmpy_single(path, {**params, **inputs}, names, n)
    assert got.shape == ref.shape == (n + 1, len(names))
    assert np.isfinite(ref).all() and np.abs(ref).max() > 0
    # identical code, inputs and times: bit-identical.  (libcosim passes the step as
    # t_{k+1} - t_k of its nanosecond clock, not h: with do_step(t_k, h) the results differ
    # in the last bits, about 1e-15 relative.)
    np.testing.assert_array_equal(got, ref)


# -------------------------------------------------------------------------- three FMUs
def _orchestrator(fmu_dir: Path, params: dict, n: int, algorithm: str, record: dict) -> dict:
    sc = parse_scenario({
        "name": "libcosim-compare",
        "experiment": {"start": 0.0, "stop": n * H, "step": H, "algorithm": algorithm},
        "components": {u: {"fmu": m, "parameters": params[u]}
                       for u, m in (("plant", "HelixPlant"), ("actuator", "RpmActuator"),
                                    ("tracker", "Tracker"))},
        "outputs": {"variables": [f"{u}.{v}" for u, vs in record.items() for v in vs]},
    })
    res = run_scenario(sc, fmu_dir=fmu_dir)
    assert res.complete, res.error
    return {u: np.column_stack([res.columns[f"{u}.{v}"] for v in vs]) for u, vs in record.items()}


THREE_PARAMS = {"plant": {"eta1": 5.0, "position_mode": 1},
                "actuator": {"mode": 2, "f": 2.0, "p": 0.075, "moment": 18.89},
                "tracker": {"seed": 3}}
RECORD = {"plant": STATES + ["vx", "wx", "Bx", "By", "Bz"],
          "actuator": MAGNET,
          "tracker": ["est_x", "est_y", "est_z", "cam1_x", "cam2_z"]}


def _libcosim_three(fmu_path, n: int) -> dict:
    lc = LibcosimRun()
    for unit, model in (("plant", "HelixPlant"), ("actuator", "RpmActuator"), ("tracker", "Tracker")):
        lc.add(unit, fmu_path(model), THREE_PARAMS[unit])
    # the default wiring (helixcosim.cosim.scenario.default_connections, sensitivities off)
    for m in MAGNET:
        lc.connect(f"actuator.{m}", f"plant.{m}")
    for c in ("x", "y", "z"):
        lc.connect(f"plant.{c}", f"actuator.robot_{c}")
    for s in STATES:
        lc.connect(f"plant.{s}", f"tracker.{s}")
    for unit, names in RECORD.items():
        lc.observe(unit, names)
    lc.step(n)
    return {u: lc.series(u, vs) for u, vs in RECORD.items()}


def test_three_fmus_libcosim_matches_orchestrator_jacobi(fmu_path, fmu_dir):
    """libcosim's fixed-step algorithm is Jacobi: every unit steps from the inputs transferred
    before the step.  It passes values between the units while they are in initialisation mode,
    when RpmActuator has not computed its outputs yet; HelixPlant therefore checks its magnet
    inputs at the first step instead of at fmi2ExitInitializationMode.  From the first step on
    the run equals the orchestrator's Jacobi run to the last bits (libcosim counts time in
    integer nanoseconds, so its step lengths differ from 0.01 s in the last bit); at t = 0 the
    plant's magnet-dependent outputs, read by libcosim before the magnet inputs were valid, are
    not compared."""
    n = 60
    lc = _libcosim_three(fmu_path, n)
    jac = _orchestrator(fmu_dir, THREE_PARAMS, n, "jacobi", RECORD)
    for unit in RECORD:
        assert lc[unit].shape == jac[unit].shape
        assert np.isfinite(lc[unit]).all()
    # the robot swims (+x) and the tracker follows it
    assert lc["plant"][-1, 0] > 1e-4
    assert np.abs(lc["tracker"][10:, 0] - lc["plant"][10:, 0]).max() < 2e-3
    assert np.array_equal(lc["plant"][0, :6], jac["plant"][0, :6])  # the initial state itself
    for unit in RECORD:
        assert _worst_relative(lc[unit][1:], jac[unit][1:]) <= 1e-12, unit


# -------------------------------------------------------------------------- failures
_BAD_PARAMETER = textwrap.dedent("""
    import json, sys
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy._internal import get_last_error_message
    log_output_level(CosimLogLevel.FATAL)
    path = sys.argv[1]
    vr = {v.name: v.valueReference for v in read_model_description(path).modelVariables}
    ex = CosimExecution.from_step_size(10_000_000)
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name="plant"))
    ok_init = ex.real_initial_value(idx, vr["eta1"], -1.0)
    ok_step = ex.step(3)
    st = ex.status()
    print(json.dumps({"initial_value": ok_init, "step": ok_step, "state": int(st.state),
                      "error_code": int(st.error_code), "time_ns": int(st.current_time),
                      "message": get_last_error_message()}))
""")


def test_bad_parameter_is_a_libcosim_failure_not_a_crash(fmu_path):
    proc = subprocess.run([sys.executable, "-c", _BAD_PARAMETER, str(fmu_path("HelixPlant"))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["initial_value"] is True, out  # libcosim accepts the value itself ...
    assert out["step"] is False, out          # ... the step is refused,
    assert out["state"] == 2, out             # the execution is in its ERROR state
    assert "plant" in out["message"], out     # naming the instance,
    assert out["time_ns"] == 0, out           # and time never advanced


# -------------------------------------------------------------------------- host check
def test_hostcheck_finds_libpython():
    proc = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    facts = json.loads(proc.stdout)
    lib = Path(facts["libpython"])
    assert lib.is_file() and lib.name.startswith("libpython3") and ".so" in lib.name
    text = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck"], capture_output=True,
                          text=True, timeout=120).stdout
    assert f"LD_PRELOAD={lib}" in text


def test_hostcheck_reports_a_missing_python(tmp_path):
    env = {**os.environ, "PATH": str(tmp_path)}  # no python3 on PATH
    proc = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck"], capture_output=True,
                          text=True, timeout=60, env=env, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2
    assert "no python3 on PATH" in proc.stderr
