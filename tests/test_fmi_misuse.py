"""Long file: the answers of every model to FMI misuse, one section per kind of misuse.

FMI call-order misuse: a host that calls the FMUs out of order, with bad arguments
or with a state that is not theirs gets a refusal, not a crash.

What pythonfmu 0.7 lets an FMU report (found with a probe FMU, see the glue's TableSlave):
its C++ wrapper returns fmi2OK from every call whose Python method returns, whatever it
returns, except fmi2DoStep, where ``False`` becomes fmi2Discard; a Python exception becomes
fmi2Fatal, after which the instance is unusable and a later call or the process exit can crash.
So the glue (a lifecycle state machine in ``helixcosim.units.glue.TableSlave``) never raises:

* a refused fmi2DoStep returns fmi2Discard (fmpy raises ``FMICallException`` with status 2),
  and leaves the instance as it was (a correct step still works afterwards);
* any other refused call returns fmi2OK, logs one fmi2Error message naming the call, the state
  and the reason, and marks the instance failed: the next fmi2DoStep returns fmi2Discard and
  repeats the reason (the host is told at the next step at the latest), until fmi2Reset or
  fmi2SetFMUstate with a state saved before the refusal.

Reading values after fmi2Terminate is not misuse: FMI 2.0 allows fmi2Get* in the terminated
state (the final values), and so does the glue.

Crashes that no FMU code can prevent (they happen in pythonfmu's C++ before or after any Python
runs) are run in child processes: fmi2FreeInstance twice (a double free in C++), fmi2SetFMUstate
with a pointer that is not a state (dereferenced as a Python object) or NULL (fmi2Fatal).  The
orchestrator's own wrapper (``FmuUnit.free``) is idempotent.

With libcosim (libcosimpy), the misuse a user can provoke: stepping on after a failed step,
changing a fixed parameter during the run, unknown variable references.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from helixcosim.cosim.units import FmuUnit

MODELS = ("HelixPlant", "RpmActuator", "Tracker")
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
_STATUS = {"OK": 0, "WARNING": 1, "DISCARD": 2, "ERROR": 3, "FATAL": 4, "PENDING": 5}
H = 0.01
# an input of each model whose non-finite value fails the step
NAN_INPUT = {"HelixPlant": "magnet_x", "RpmActuator": "robot_x", "Tracker": "x"}


class Model:
    def __init__(self, name: str, path: Path, unzip: str):
        self.name, self.path, self.unzip = name, path, unzip
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}

    def first(self, causality: str, typ: str = "Real", variability: str | None = None):
        return next(v for v in self.md.modelVariables if v.causality == causality
                    and v.type == typ and (variability is None or v.variability == variability))


@pytest.fixture(scope="module", params=MODELS)
def model(request, fmu_path, tmp_path_factory) -> Model:
    path = fmu_path(request.param)
    return Model(request.param, path,
                 extract(str(path), unzipdir=str(tmp_path_factory.mktemp(request.param))))


class Instance:
    """One low-level fmpy instance; the FMU's log messages go to :attr:`messages` as
    (status, text) and fmpy's record of every call (with its returned status) to :attr:`calls`."""

    def __init__(self, model: Model, name: str = "misuse"):
        self.model, self.name = model, name
        self.messages: list[tuple[int, str]] = []
        self.calls: list[str] = []

        def log(_env, _inst, status, _cat, msg):
            self.messages.append((int(status), msg.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._keep = (cb, log)  # the callbacks must live as long as the instance
        self.fmu = FMU2Slave(guid=model.md.guid, unzipDirectory=model.unzip,
                             modelIdentifier=model.md.coSimulation.modelIdentifier,
                             instanceName=name, fmiCallLogger=self.calls.append)
        self.fmu.instantiate(loggingOn=True, callbacks=cb)
        self.freed = False

    def call(self, method: str, *args):
        """(FMI status the call returned, its result); fmpy raises for status >= fmi2Discard."""
        try:
            result = getattr(self.fmu, method)(*args)
        except FMICallException as exc:
            return exc.status, None
        return _STATUS[re.search(r"-> (\w+)$", self.calls[-1]).group(1)], result

    def start(self) -> None:
        """setupExperiment(0) and enterInitializationMode."""
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()

    def initialise(self) -> None:
        n = len(self.messages)
        self.start()
        self.fmu.exitInitializationMode()
        assert self.errors(n) == [], self.messages[n:]

    def errors(self, since: int = 0) -> list[str]:
        return [m for s, m in self.messages[since:] if s >= ERROR]

    def refusal(self, since: int, *needles: str) -> str:
        """The fmi2Error message logged since ``since`` that contains every needle."""
        hits = [m for m in self.errors(since) if all(n in m for n in needles)]
        assert hits, f"no fmi2Error message containing {needles}: {self.messages[since:]}"
        return hits[0]

    def close(self) -> None:
        if not self.freed:
            self.freed = True
            try:
                self.fmu.terminate()
            except FMICallException:
                pass
            self.fmu.freeInstance()


@pytest.fixture
def make(model):
    made: list[Instance] = []

    def new(m: Model | None = None, name: str = "misuse") -> Instance:
        made.append(Instance(m or model, name))
        return made[-1]

    yield new
    for inst in made:
        inst.close()


def assert_step_refused_with(inst: Instance, t: float, *needles: str) -> None:
    """The next step is refused (fmi2Discard) and its message repeats the earlier refusal."""
    n = len(inst.messages)
    assert inst.call("doStep", t, H)[0] == DISCARD
    inst.refusal(n, f"{inst.name}: fmi2DoStep at t={t!r} s refused after an earlier failure",
                 *needles)


# ----------------------------------------------------------------- lifecycle order
def test_do_step_before_enter_initialization_mode(make):
    inst = make()
    inst.fmu.setupExperiment(startTime=0.0)
    assert inst.call("doStep", 0.0, H)[0] == DISCARD
    msg = inst.refusal(0, "misuse: fmi2DoStep refused in state 'instantiated'",
                       "expected state 'initialised'", "fmi2EnterInitializationMode")
    assert "t=0.0 s" in msg
    # nothing was changed: the right order still works
    n = len(inst.messages)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.errors(n) == []


def test_do_step_before_exit_initialization_mode(make):
    inst = make()
    inst.start()
    assert inst.call("doStep", 0.0, H)[0] == DISCARD
    inst.refusal(0, "fmi2DoStep refused in state 'initialisation mode'",
                 "call fmi2ExitInitializationMode first")
    n = len(inst.messages)
    inst.fmu.exitInitializationMode()
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.errors(n) == []


def test_enter_initialization_mode_twice(make):
    inst = make()
    inst.start()
    assert inst.call("enterInitializationMode")[0] == OK  # pythonfmu cannot return an error here
    inst.refusal(0, "fmi2EnterInitializationMode refused in state 'initialisation mode'",
                          "expected state 'instantiated'", "already called")
    n = len(inst.messages)
    assert inst.call("exitInitializationMode")[0] == OK
    inst.refusal(n, "fmi2ExitInitializationMode refused", "not done after an earlier failure")
    assert_step_refused_with(inst, 0.0, "fmi2EnterInitializationMode refused")
    # fmi2Reset starts again
    assert inst.call("reset")[0] == OK
    n = len(inst.messages)
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.errors(n) == []


def test_exit_initialization_mode_without_enter(make):
    inst = make()
    inst.fmu.setupExperiment(startTime=0.0)
    assert inst.call("exitInitializationMode")[0] == OK
    inst.refusal(0, "fmi2ExitInitializationMode refused in state 'instantiated'",
                 "expected state 'initialisation mode'", "call fmi2EnterInitializationMode first")
    assert_step_refused_with(inst, 0.0, "fmi2ExitInitializationMode refused")


def test_setup_experiment_after_enter(make):
    inst = make()
    inst.start()
    assert inst.call("setupExperiment", None, 1.0)[0] == OK
    inst.refusal(0, "fmi2SetupExperiment refused in state 'initialisation mode'",
                 "expected state 'instantiated'")
    inst.fmu.exitInitializationMode()
    assert_step_refused_with(inst, 0.0, "fmi2SetupExperiment refused")


def test_after_terminate(make, model):
    inst = make()
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    inp = model.first("input")
    out = model.first("output")
    before = inst.fmu.getReal([inp.valueReference, out.valueReference])
    assert inst.call("terminate")[0] == OK
    n = len(inst.messages)
    # setReal after fmi2Terminate: refused (fmi2OK is all pythonfmu can return), logged, no effect
    assert inst.call("setReal", [inp.valueReference], [0.123])[0] == OK
    inst.refusal(n, f"fmi2SetReal refused in state 'terminated': {inp.name} = 0.123",
                 "after fmi2Terminate")
    # fmi2GetReal after fmi2Terminate is allowed by FMI 2.0 (reading the final values)
    m = len(inst.messages)
    status, after = inst.call("getReal", [inp.valueReference, out.valueReference])
    assert status == OK and after == before and inst.errors(m) == []
    # fmi2DoStep after fmi2Terminate
    assert inst.call("doStep", H, H)[0] == DISCARD
    inst.refusal(m, "fmi2DoStep refused in state 'terminated'", "no step after fmi2Terminate",
                 "fmi2Reset")
    # terminate twice
    assert inst.call("terminate")[0] == OK
    inst.refusal(m, "fmi2Terminate refused in state 'terminated'", "already called")
    # fmi2Reset makes a fresh instance
    assert inst.call("reset")[0] == OK
    k = len(inst.messages)
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.errors(k) == []


def test_terminate_before_initialisation(make):
    inst = make()
    inst.start()
    assert inst.call("terminate")[0] == OK
    inst.refusal(0, "fmi2Terminate refused in state 'initialisation mode'",
                 "expected state 'initialised'")


# ------------------------------------------------------------------- step arguments
@pytest.mark.parametrize("h", [-0.01, 0.0, math.nan, math.inf])
def test_bad_step_size(make, h):
    inst = make()
    inst.initialise()
    assert inst.call("doStep", 0.0, h)[0] == DISCARD
    inst.refusal(0, "fmi2DoStep refused in state 'initialised'",
                 f"communicationStepSize = {h!r} s is not a positive finite number")
    n = len(inst.messages)  # the refused step changed nothing
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.errors(n) == []


def test_communication_point_must_continue(make):
    inst = make()
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    assert inst.call("doStep", H, H)[0] == OK
    y = inst.fmu.getReal([inst.model.first("output").valueReference])
    for t, needle in ((0.0, "is before the end of the previous step (0.02 s"),  # backwards
                      (H, "is before the end"),
                      (5 * H, "is after the end of the previous step"),        # skips ahead
                      (math.nan, "currentCommunicationPoint = nan s is not finite")):
        n = len(inst.messages)
        assert inst.call("doStep", t, H)[0] == DISCARD, t
        inst.refusal(n, "fmi2DoStep refused in state 'initialised'", needle)
    # nothing moved, and the right time still steps (rounding of t_k + h vs t_{k+1} is accepted)
    assert inst.fmu.getReal([inst.model.first("output").valueReference]) == y
    n = len(inst.messages)
    assert inst.call("doStep", 2 * H * (1 + 1e-15), H)[0] == OK
    assert inst.errors(n) == []


def test_going_back_with_a_saved_state(make):
    """The legitimate way back in time: fmi2SetFMUstate also restores the FMU's time."""
    inst = make()
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    state = inst.fmu.getFMUstate()
    assert inst.call("doStep", H, H)[0] == OK
    inst.fmu.setFMUstate(state)
    assert inst.call("doStep", 2 * H, H)[0] == DISCARD  # the restored time is H
    assert inst.call("doStep", H, H)[0] == OK
    inst.fmu.freeFMUstate(state)


# ------------------------------------------------------------------------ variables
def test_fixed_parameter_after_initialisation(make, model):
    inst = make()
    inst.initialise()
    par = model.first("parameter", variability="fixed")
    old = inst.fmu.getReal([par.valueReference])
    assert inst.call("setReal", [par.valueReference], [old[0] * 2 + 1])[0] == OK
    inst.refusal(0, f"fmi2SetReal refused in state 'initialised': {par.name} is a fixed parameter",
                 "settable only before fmi2ExitInitializationMode")
    assert inst.fmu.getReal([par.valueReference]) == old  # unchanged
    assert_step_refused_with(inst, 0.0, par.name, "fixed parameter")
    # an Integer one the same way
    ipar = model.first("parameter", "Integer")
    inst2 = make(name="misuse2")
    inst2.initialise()
    assert inst2.call("setInteger", [ipar.valueReference], [12345])[0] == OK
    inst2.refusal(0, f"fmi2SetInteger refused in state 'initialised': {ipar.name} is a fixed "
                     "parameter")


def test_fixed_parameter_before_initialisation_is_fine(make, model):
    inst = make()
    par = model.first("parameter", variability="fixed")
    inst.start()
    value = inst.fmu.getReal([par.valueReference])
    inst.fmu.setReal([par.valueReference], value)  # in initialisation mode: allowed
    inst.fmu.exitInitializationMode()
    assert inst.errors() == []
    assert inst.call("doStep", 0.0, H)[0] == OK


def test_unknown_value_reference(make, model):
    inst = make()
    inst.initialise()
    bad = max(v.valueReference for v in model.md.modelVariables) + 1000
    assert inst.call("setReal", [bad], [1.0])[0] == OK
    inst.refusal(0, "fmi2SetReal refused in state 'initialised'",
                 f"value reference {bad} is not a variable of {model.name}")
    n = len(inst.messages)
    status, got = inst.call("getReal", [bad, model.first("output").valueReference])
    assert status == OK and math.isnan(got[0]) and math.isfinite(got[1])
    inst.refusal(n, "fmi2GetReal refused", f"value reference {bad} is not a variable")
    n = len(inst.messages)
    assert inst.call("getBoolean", [bad])[0] == OK
    inst.refusal(n, "fmi2GetBoolean refused", f"value reference {bad}")
    assert_step_refused_with(inst, 0.0, f"value reference {bad}")


def test_wrong_type_and_output_are_refused(make, model):
    inst = make()
    inst.initialise()
    ipar = model.first("parameter", "Integer")
    assert inst.call("setReal", [ipar.valueReference], [1.0])[0] == OK
    inst.refusal(0, f"value reference {ipar.valueReference} is {ipar.name}, an Integer variable, "
                    "not Real")
    out = model.first("output")
    inst2 = make(name="misuse2")
    inst2.initialise()
    assert inst2.call("setReal", [out.valueReference], [1.0])[0] == OK
    inst2.refusal(0, f"{out.name} is an output and cannot be set")
    assert_step_refused_with(inst2, 0.0, out.name)


# ---------------------------------------------------------------------------- state
def _other(model: Model) -> str:
    return MODELS[(MODELS.index(model.name) + 1) % len(MODELS)]


def test_foreign_state_is_refused(make, model, fmu_path, tmp_path):
    other_name = _other(model)
    other_path = fmu_path(other_name)
    other = make(Model(other_name, other_path, extract(str(other_path), str(tmp_path))), "other")
    other.initialise()
    foreign = other.fmu.getFMUstate()
    blob = other.fmu.serializeFMUstate(foreign)

    inst = make()
    inst.initialise()
    assert inst.call("doStep", 0.0, H)[0] == OK
    good = inst.fmu.getFMUstate()  # saved before any refusal
    # a state of another FMU (a valid state object, but not this model's)
    assert inst.call("setFMUstate", foreign)[0] == OK
    inst.refusal(0, "fmi2SetFMUstate refused in state 'initialised'",
                 f"saved by a '{other_name}' FMU, not by {model.name}", "unchanged")
    assert_step_refused_with(inst, H, other_name)
    # the same as serialised bytes, deserialised here
    n = len(inst.messages)
    status, restored = inst.call("deSerializeFMUstate", blob)
    assert status == OK
    inst.fmu.setFMUstate(restored)
    inst.refusal(n, "fmi2SetFMUstate refused", f"saved by a '{other_name}' FMU")
    inst.fmu.freeFMUstate(restored)
    # bytes that are no state at all, and a damaged state of this model
    own = inst.fmu.serializeFMUstate(good)
    for data, needle in ((b"\x80\x04garbage", "not a serialised state of"),
                         (own[:len(own) // 2], f"a damaged {model.name} state")):
        n = len(inst.messages)
        garbage = inst.fmu.deSerializeFMUstate(data)
        inst.fmu.setFMUstate(garbage)
        inst.refusal(n, "fmi2SetFMUstate refused", needle)
        inst.fmu.freeFMUstate(garbage)
    # a state saved before the refusals brings the instance back
    n = len(inst.messages)
    inst.fmu.setFMUstate(good)
    assert inst.call("doStep", H, H)[0] == OK
    assert inst.errors(n) == []
    inst.fmu.freeFMUstate(good)
    other.fmu.freeFMUstate(foreign)


def test_state_restores_into_a_fresh_instance(make, model):
    """A serialised state of an initialised instance continues, bit-identically, in an
    instance that was never initialised (the glue builds its physics from the saved
    parameters before restoring the saved attributes)."""
    src = make(name="src")
    src.initialise()
    out = [v.valueReference for v in model.md.modelVariables if v.causality == "output"
           and v.type == "Real"]
    for k in range(3):
        src.fmu.doStep(k * H, H)
    state = src.fmu.getFMUstate()
    blob = src.fmu.serializeFMUstate(state)
    src.fmu.freeFMUstate(state)
    expected = []
    for k in range(3, 6):
        src.fmu.doStep(k * H, H)
        expected.append(src.fmu.getReal(out))

    dst = make(name="dst")  # only instantiated
    restored = dst.fmu.deSerializeFMUstate(blob)
    dst.fmu.setFMUstate(restored)
    dst.fmu.freeFMUstate(restored)
    got = []
    for k in range(3, 6):
        assert dst.call("doStep", k * H, H)[0] == OK, dst.messages
        got.append(dst.fmu.getReal(out))
    assert got == expected
    assert dst.errors() == []


# ------------------------------------------------------------- freeing, and crashes
def test_fmu_unit_free_is_idempotent(model):
    unit = FmuUnit(model.path, "twice")
    unit.initialize({}, 0.0)
    unit.do_step(0.0, H)
    unit.free()
    unit.free()  # the second call does nothing (fmi2FreeInstance twice would crash, see below)
    assert not Path(unit._tmp).exists()


_CHILD = textwrap.dedent("""
    import ctypes, json, sys
    from fmpy import calloc, extract, free, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    path, case = sys.argv[1], sys.argv[2]
    md = read_model_description(path)

    def log(_env, _inst, status, _cat, msg):
        print(json.dumps({"log": int(status), "msg": msg.decode(errors="replace")}), flush=True)

    def report(**kw):
        print(json.dumps(kw), flush=True)

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(log)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="child")
    fmu.instantiate(loggingOn=True, callbacks=cb)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.01)
    fmu.terminate()
    if case == "free_twice":
        fmu.fmi2FreeInstance(fmu.component)
        report(step="first fmi2FreeInstance returned")
        fmu.fmi2FreeInstance(fmu.component)
        report(step="second fmi2FreeInstance returned")
    elif case in ("garbage_state", "null_state"):
        buf = ctypes.create_string_buffer(256)  # zeros: no Python object
        ptr = ctypes.c_void_p(None if case == "null_state" else ctypes.addressof(buf))
        report(step="calling fmi2SetFMUstate")
        try:
            fmu.setFMUstate(ptr)
            report(step="fmi2SetFMUstate returned", status=0)
        except FMICallException as exc:
            report(step="fmi2SetFMUstate returned", status=exc.status)
    report(step="end")
""")


def _child(model: Model, case: str) -> tuple[int, list[dict], str]:
    env = {**os.environ, "LIBC_FATAL_STDERR_": "1"}  # glibc's abort message to stderr, not the tty
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(model.path), case],
                          capture_output=True, text=True, timeout=180, env=env)
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    return proc.returncode, lines, proc.stderr


def test_free_instance_twice_crashes_only_a_child_process(model):
    """fmi2FreeInstance returns void; a second call gets the dangling pointer and pythonfmu's
    C++ deletes the same object again.  No FMU code runs in between, so this cannot be made
    safe inside the FMU: glibc detects the double free and aborts the process.  A host must
    free each instance once (the orchestrator's FmuUnit.free is idempotent)."""
    rc, lines, err = _child(model, "free_twice")
    steps = [x.get("step") for x in lines]
    assert "first fmi2FreeInstance returned" in steps
    assert "second fmi2FreeInstance returned" not in steps
    assert rc == -signal.SIGABRT, (rc, err[-2000:])
    assert "double free" in err, err[-2000:]


def test_garbage_state_pointer_crashes_only_a_child_process(model):
    """fmi2SetFMUstate with a pointer that is not a state: pythonfmu's C++ hands it to Python
    as an object before any FMU code runs (a segmentation fault).  Not preventable in the FMU."""
    rc, lines, err = _child(model, "garbage_state")
    steps = [x.get("step") for x in lines]
    assert "calling fmi2SetFMUstate" in steps and "fmi2SetFMUstate returned" not in steps
    assert rc == -signal.SIGSEGV, (rc, err[-2000:])


def test_null_state_pointer_is_fatal(model):
    """fmi2SetFMUstate(NULL) fails in pythonfmu's C++ before Python runs: fmi2Fatal with
    pythonfmu's message.  (After fmi2Fatal the instance is unusable; the child's exit status
    is not asserted: its later calls and shutdown use memory pythonfmu released.)"""
    rc, lines, err = _child(model, "null_state")
    ret = [x for x in lines if x.get("step") == "fmi2SetFMUstate returned"]
    assert ret and ret[0]["status"] == FATAL, (rc, lines, err[-2000:])
    assert any(x.get("log") == FATAL and "NULL object passed to Py_BuildValue" in x["msg"]
               for x in lines), lines


# ---------------------------------------------------------------------------- libcosim
_LIBCOSIM = textwrap.dedent("""
    import json, sys
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy._internal import get_last_error_message
    log_output_level(CosimLogLevel.ERROR)  # libcosim prints the FMU's fmi2Error messages (stdout)
    path, case, name = sys.argv[1], sys.argv[2], sys.argv[3]
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ex = CosimExecution.from_step_size(10_000_000)
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name="unit"))
    man = CosimManipulator.create_override()
    ex.add_manipulator(man)
    out = []

    def rec(what, ret):
        st = ex.status()
        out.append({"what": what, "ret": ret, "state": int(st.state), "t_ns": int(st.current_time),
                    "message": get_last_error_message()})

    if case == "unknown_reference":
        bad = max(vr.values()) + 1000
        rec("initial_value", ex.real_initial_value(idx, bad, 1.0))
        rec("step", ex.step(2))
        rec("override", man.slave_real_values(idx, [bad], [1.0]))
        rec("connect", ex.connect_real_variables(idx, bad, idx, bad + 1) == 0)
        rec("step_after", ex.step(2))
    else:
        rec("step", ex.step(2))
        value = float("nan") if case == "failed_step" else 1.0
        rec("override", man.slave_real_values(idx, [vr[name]], [value]))
        rec("step_fails", ex.step(1))
        rec("step_again", ex.step(1))
        rec("steps_again", ex.step(5))
    print(json.dumps(out))
""")


def _libcosim(model: Model, case: str, name: str = "") -> tuple[list[dict], str]:
    import libcosimpy  # noqa: F401 - a declared test dependency
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM, str(model.path), case, name],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]  # the process lives
    *log, last = proc.stdout.strip().splitlines()
    return {r["what"]: r for r in json.loads(last)}, "\n".join(log)


def _assert_failed_and_stays_failed(res: dict) -> None:
    assert res["step"]["ret"] is True and res["step"]["t_ns"] == 20_000_000
    assert res["override"]["ret"] is True
    for what in ("step_fails", "step_again", "steps_again"):
        r = res[what]
        assert r["ret"] is False, what          # refused ...
        assert r["state"] == 2, what           # the execution is in its ERROR state ...
        assert r["t_ns"] == 20_000_000, what   # ... and time does not advance
        assert "unit" in r["message"], what    # the message names the instance


def test_libcosim_continuing_after_a_failed_step(model):
    name = NAN_INPUT[model.name]
    res, log = _libcosim(model, "failed_step", name)
    _assert_failed_and_stays_failed(res)
    # the FMU's reason reached libcosim's log, and every later step repeats it
    assert f"{name} = nan is not finite" in log, log[-3000:]
    assert "fmi2DoStep at t=0.02 s refused after an earlier failure" in log, log[-3000:]


def test_libcosim_fixed_parameter_changed_during_the_run(model):
    par = model.first("parameter", variability="fixed")
    res, log = _libcosim(model, "fixed_parameter", par.name)
    _assert_failed_and_stays_failed(res)
    assert f"fmi2SetReal refused in state 'initialised': {par.name} is a fixed parameter" in log, \
        log[-3000:]
    assert "refused after an earlier failure" in log, log[-3000:]


def test_libcosim_unknown_variable_reference(model):
    """libcosim checks value references against the model description itself: the calls fail
    with its message, the FMU never sees them, and the execution goes on."""
    res, _ = _libcosim(model, "unknown_reference")
    for what in ("initial_value", "override", "connect"):
        assert res[what]["ret"] is False, what
        assert str(max(v.valueReference for v in model.md.modelVariables) + 1000) in \
            res[what]["message"], res[what]
    assert res["step"]["ret"] is True and res["step_after"]["ret"] is True
    assert res["step_after"]["state"] != 2 and res["step_after"]["t_ns"] == 40_000_000
