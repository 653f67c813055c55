"""The RpmActuator FMU's tangent variables (units/TANGENTS.md, issue 17) through fmpy.

The built FMU (FMU2Slave), driven ~50 steps with time-varying inputs and input tangents, must
publish exactly the tangent outputs of the pure model (``RpmActuatorModel.step(..., tangents)``)
given the same inputs, in modes 0 and 2, with and without a parameter seed; a get/set (and a
serialise/de-serialise) FMU state round trip keeps them; a bad ``tan{k}_param`` is refused at
initialisation, naming it and its value.  (The tangents' agreement with central differences is
tested on the pure model: ``tests/test_actuator_tangents.py``.)
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from helixcosim.units.actuator.rpmactuator.interface import INPUTS, STATE_OUTPUTS
from helixcosim.units.glue.tangents import N_TAN, tangent_name, tangent_names
from helixcosim.units.actuator.rpmactuator.model import OUTPUT_NAMES, TANGENT_STATE_NAMES, RpmActuatorModel
from helixcosim.units.actuator.rpmactuator.params import ActuatorInputs, ActuatorParams
from fmuinstance import FmuInstance, unzip_fixture
from test_actuator_tangents import actuator_inputs

TANGENT_OUTPUT_NAMES = tangent_names(TANGENT_STATE_NAMES)

H = 0.01
N_STEPS = 50
INPUT_NAMES = [name for name, *_ in INPUTS]
VALUE_NAMES = [name for name, *_ in STATE_OUTPUTS]


def inputs(t: float) -> dict[str, float]:
    """The inputs of the model's own tangent tests (smooth, away from every clip and switch)."""
    return actuator_inputs(t, "")


_RNG = np.random.default_rng(17)
_AMP = _RNG.normal(size=(N_TAN, len(INPUT_NAMES), 3))


def input_tangents(t: float, dirs: tuple[int, ...]) -> dict[str, list[float]]:
    """Time-varying d(input)/dλ_k for the directions ``dirs`` (the others 0)."""
    return {u: [float(_AMP[k, i, 0] + _AMP[k, i, 1] * math.sin(7.0 * t + _AMP[k, i, 2])) * 1e-2
                if k in dirs else 0.0 for k in range(N_TAN)]
            for i, u in enumerate(INPUT_NAMES)}


CASES = {
    # mode 0 velocity commands, f_cmd followed, spin axis commanded; the field-axis variant
    "m0_input_only": (dict(mode=0, cmd_kind=0, use_f_cmd=True), ("", "", "", ""), (0, 2)),
    "m0_seeded": (dict(mode=0, cmd_kind=0, use_f_cmd=True), ("", "axis_tau", "", "arm_wn"),
                  (0, 1)),
    "m0_field_seeded": (dict(mode=0, cmd_kind=1, axis_from_field=True, magnet0_x=0.01,
                             magnet0_y=-0.006), ("phase0", "", "arm_a_max", ""), (1, 2)),
    # mode 2: of the inputs only f_cmd (use_f_cmd) reaches the magnet outputs
    "m2_input_only": (dict(mode=2, use_f_cmd=True), ("", "", "", ""), (1, 3)),
    "m2_seeded": (dict(mode=2, use_f_cmd=True), ("p", "", "f", "moment"), (0, 1, 2)),
}


def pure_run(params: dict, seeds: tuple[str, ...], dirs: tuple[int, ...]):
    """Values (n+1, 12) and tangents (n+1, N_TAN*12) of the pure model."""
    model = RpmActuatorModel(ActuatorParams.from_mapping(params), seeds)
    state = model.initial_state()
    idx = [OUTPUT_NAMES.index(n) for n in VALUE_NAMES]
    vals, tans = [], []

    def record():
        out, tan = model.all_output_values(state)
        vals.append([out[i] for i in idx])
        tans.append(tan)

    record()
    for k in range(N_STEPS):
        t = k * H
        state, _ = model.step(state, ActuatorInputs.from_mapping(inputs(t)), H,
                              input_tangents(t, dirs))
        record()
    return np.array(vals), np.array(tans)


def _Run(unzip, params):
    """One RpmActuator instance, initialised with ``params``."""
    return FmuInstance(unzip, params, "act")


unzip = unzip_fixture("RpmActuator")


def _fmu_inputs(t: float, dirs: tuple[int, ...]) -> dict[str, float]:
    u = dict(inputs(t))
    for name, col in input_tangents(t, dirs).items():
        u.update((tangent_name(k, name), x) for k, x in enumerate(col))
    return u


@pytest.mark.parametrize("case", list(CASES))
def test_fmu_tangents_equal_the_pure_model(unzip, case):
    params, seeds, dirs = CASES[case]
    vals, tans = pure_run(params, seeds, dirs)
    r = _Run(unzip, {**params, **{f"tan{k}_param": s for k, s in enumerate(seeds)}})
    assert r.fmu.getString([r.vr["tan1_param"].valueReference]) in ([seeds[1]],
                                                                     [seeds[1].encode()])
    np.testing.assert_array_equal(r.get(TANGENT_OUTPUT_NAMES), tans[0])  # initialisation
    t, state, blob = 0.0, None, None
    for i in range(N_STEPS):
        u = _fmu_inputs(t, dirs)
        r.set(u)
        if i == 25:  # the held input tangents and the state's tangent columns are FMU state
            state = r.fmu.getFMUstate()
            blob = r.fmu.serializeFMUstate(state)
            r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            r.set({n: 0.5 for n in u if n.startswith("tan")})
            r.fmu.doStep(currentCommunicationPoint=t + H, communicationStepSize=0.03)
            assert not np.array_equal(r.get(TANGENT_OUTPUT_NAMES), tans[i + 1])
            r.fmu.setFMUstate(state)
        if i == 40:  # the same through the serialised bytes, without setting the inputs again
            r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            r.fmu.setFMUstate(r.fmu.deSerializeFMUstate(
                r.fmu.serializeFMUstate(r.fmu.getFMUstate())))
            r.fmu.setFMUstate(restored := r.fmu.deSerializeFMUstate(blob))
            # back at step 25 with its inputs: redo 25 .. 40 (the pure run's inputs)
            np.testing.assert_array_equal(r.get(TANGENT_OUTPUT_NAMES), tans[25])
            for j in range(25, 40):
                r.set(_fmu_inputs(j * H, dirs))
                r.fmu.doStep(currentCommunicationPoint=j * H, communicationStepSize=H)
            np.testing.assert_array_equal(r.get(TANGENT_OUTPUT_NAMES), tans[40])
            r.fmu.freeFMUstate(restored)
            r.set(u)
        r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
        t = (i + 1) * H
        np.testing.assert_array_equal(r.get(TANGENT_OUTPUT_NAMES), tans[i + 1],
                                      err_msg=f"{case}, step {i}")
        np.testing.assert_array_equal(r.get(VALUE_NAMES), vals[i + 1])
    got = tans.reshape(N_STEPS + 1, N_TAN, 12)
    active = {k for k in range(N_TAN) if seeds[k] or k in dirs}
    for k in range(N_TAN):  # the active directions carry something, the others exactly 0
        assert (np.max(np.abs(got[:, k])) > 0) == (k in active), (case, k)
    r.fmu.freeFMUstate(state)
    r.close()


@pytest.mark.parametrize("name,word", [("spin_sign", "is not a Real parameter of the RpmActuator (it is an "
                                                     "Integer parameter)"),
                                       ("nope", "is not a Real parameter of the RpmActuator: expected"),
                                       ("offset_x", "cannot seed a direction in the radial mode 2")])
def test_fmu_refuses_a_bad_tangent_parameter(unzip, name, word):
    r = _Run(unzip, {"tan2_param": name})
    refusal = [m for m in r.texts if "initialisation refused" in m]
    assert refusal and f"tan2_param = {name!r}" in refusal[0] and word in refusal[0], r.texts
    r.fmu.freeInstance()


def test_fmu_refuses_non_finite_input_tangents(unzip):
    r = _Run(unzip, {})
    r.set({"tan3_robot_y": math.nan})
    with pytest.raises(FMICallException):
        r.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
    assert any("tan3_robot_y = nan is not finite" in m for m in r.texts), r.texts
    r.fmu.freeInstance()
