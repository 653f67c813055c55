"""The HelixPlant's tangent directions (units/TANGENTS.md, issue 17) against central differences.

The pure integrator is driven over 50 communication steps with magnet inputs u(t) that change
from step to step (position, velocity, moment and spin all vary, held over each step and moved
uniformly within it as the plant moves any magnet input), and with time-varying input tangents
u_k(t).  Direction k's state tangents T_k must equal central differences of whole runs of the
plant alone whose inputs are u + δ u_k, step by step, and whose seed parameter (if any) is
θ + δ.  Four directions run at once: "" with input tangents, eta2 alone (E_gel in the gel),
eta2 with input tangents, and "" without input tangents (which must stay exactly zero).
The runs that give the differences integrate no tangents, so the test cannot pass by construction.
"""
from __future__ import annotations


import numpy as np
import pytest

from helixcosim.units.glue.tangents import N_TAN
from helixcosim.units.plant.helixplant import (MAGNET_INPUTS, STATE_NAMES, MagnetState,
                                   PlantIntegrator, PlantModel, PlantParams, tangent_magnet)
from fmuinstance import FmuInstance, unzip_fixture

STEPS, H = 50, 0.02
RTOL = 1e-6
MAGNET = tuple(f"magnet_{n}" for n in MAGNET_INPUTS)

#: (position_mode, medium case); "one" = the robot wholly in medium 2, "interface" = straddling
CASES = {
    "pm1_one_medium": dict(position_mode=1, interface_point=(-0.05, 0.0, 0.0)),
    "pm1_interface": dict(position_mode=1, interface_point=(0.0, 0.0, 0.0), interface_width=1e-3),
    "pm0_one_medium": dict(position_mode=0, interface_point=(-0.05, 0.0, 0.0)),
    "pm0_interface": dict(position_mode=0, interface_point=(0.002, 0.0, 0.0), interface_width=1e-3),
    "gel_interface": dict(position_mode=1, interface_point=(0.0, 0.0, 0.0), interface_width=1e-3,
                          medium2_model="gel"),
}


def params(case: str, **theta) -> PlantParams:
    kw = {"eta1": 5.0, "eta2": 10.0, "n_segments": 48, **CASES[case]}
    kw.update(theta)
    return PlantParams(**kw)


def seeds(case: str) -> tuple[str, ...]:
    second = "E_gel" if CASES[case].get("medium2_model") == "gel" else "eta2"
    return ("", second, second, "")


def magnet_inputs(t: float, mode: int) -> np.ndarray:
    """The 12 magnet inputs at the start of the step at t: a magnet spinning near 4 Hz above
    the robot (offset in mode 1, absolute in mode 0), wandering and changing its strength."""
    w = -2 * np.pi * (4.0 + 0.5 * np.sin(3.0 * t))
    ang = 2 * np.pi * 4.0 * t
    pos = np.array([0.003 * np.sin(2.0 * t), 0.002 * np.cos(1.3 * t), 0.07 + 0.004 * np.sin(t)])
    if mode == 0:
        pos[0] += 0.8e-3 * t
    vel = np.array([0.006 * np.cos(2.0 * t), -0.0026 * np.sin(1.3 * t), 0.004 * np.cos(t)])
    m = 18.89 * (1.0 + 0.1 * np.sin(5.0 * t))
    moment = m * np.array([0.05 * np.sin(t), np.cos(ang), -np.sin(ang)])
    spin = np.array([w, 0.3 * np.sin(2.0 * t), 0.2 * np.cos(t)])
    return np.concatenate([pos, vel, moment, spin])


def input_tangents(t: float) -> np.ndarray:
    """(N_TAN, 12): directions 0 and 2 have input tangents of every kind, 1 and 3 none."""
    d = np.zeros((N_TAN, 12))
    d[0] = [1e-3 * np.cos(t), 5e-4, -2e-3 * np.sin(2 * t), 1e-3, 0.0, 2e-3 * np.cos(t),
            0.3 * np.sin(3 * t), 0.5, -0.2, 2.0 * np.cos(t), 0.1, -0.3 * np.sin(t)]
    d[2] = [-5e-4, 1e-3 * np.sin(t), 1e-3, 0.0, 1e-3 * np.cos(2 * t), 0.0,
            0.2, -0.4 * np.cos(t), 0.1 * np.sin(t), -1.5, 0.2 * np.cos(3 * t), 0.0]
    return d


def mag_of(u: np.ndarray) -> MagnetState:
    return MagnetState(u[0:3].copy(), u[3:6].copy(), u[6:9].copy(), u[9:12].copy())


def run(p: PlantParams, tangent_params=("",) * N_TAN, delta: float = 0.0, direction: int = -1,
        with_tangents: bool = True):
    """The states (STEPS + 1, 6) and tangents (STEPS + 1, 6, N_TAN) of a run whose inputs are
    u + delta u_direction (the tangents integrated only with ``with_tangents``)."""
    integ = PlantIntegrator(PlantModel(p), np.zeros(6),
                            tangent_params if with_tangents else ("",) * N_TAN)
    xs, Ts = [integ.x.copy()], [integ.T.copy()]
    for i in range(STEPS):
        t = i * H
        u = magnet_inputs(t, p.position_mode)
        d = input_tangents(t)
        if direction >= 0:
            u = u + delta * d[direction]
        mag = mag_of(u)
        integ.advance(H, tangent_magnet(mag, d) if with_tangents else mag)
        xs.append(integ.x.copy())
        Ts.append(integ.T.copy())
    return np.array(xs), np.array(Ts)


def central(case: str, k: int, seed: str) -> np.ndarray:
    """d x / d λ_k by central differences of runs without tangents (STEPS + 1, 6)."""
    base = params(case)
    delta_u = 1e-4  # the input tangents are O(1e-3) m, O(0.3) A m², O(1) rad/s per unit λ
    delta = delta_u
    if seed:
        delta = 1e-6 * getattr(base, seed)  # truncation ~ (δ/θ)²: 5e-7 at 1e-5, 5e-9 here
    direction = k if np.any(input_tangents(0.0)[k] != 0) else -1
    out = []
    for s in (1.0, -1.0):
        p = params(case, **({seed: getattr(base, seed) + s * delta} if seed else {}))
        out.append(run(p, delta=s * delta, direction=direction, with_tangents=False)[0])
    return (out[0] - out[1]) / (2.0 * delta)


def rel_error(tan: np.ndarray, fd: np.ndarray) -> float:
    """max over the run of |tan - fd| per state component, over that component's largest |fd|."""
    scale = np.abs(fd).max(axis=0)
    assert np.all(scale > 0), scale
    return float((np.abs(tan - fd).max(axis=0) / scale).max())


@pytest.mark.parametrize("case", list(CASES))
def test_state_tangents_equal_central_differences(case):
    p = params(case)
    sd = seeds(case)
    x, T = run(p, sd)
    x_plain, T_plain = run(p, with_tangents=False)
    assert np.array_equal(x, x_plain)  # the tangents do not touch the state
    assert np.all(T_plain == 0.0)
    assert np.all(T[:, :, 3] == 0.0)  # "" without input tangents: exactly zero
    for k in range(3):
        fd = central(case, k, sd[k])
        err = rel_error(T[:, :, k], fd)
        print(f"{case} direction {k} ({sd[k]!r}{' + inputs' if k != 1 else ''}): "
              f"max relative deviation {err:.2e}")
        assert err < RTOL, (case, k, err)
    # the seed and the inputs add up: direction 2 (seed + inputs) = the seed alone (1) + inputs
    _, T_in = run(p, ("", "", "", ""))  # direction 2's inputs without its seed
    np.testing.assert_allclose(T[:, :, 2], T[:, :, 1] + T_in[:, :, 2],
                               atol=1e-12 * np.abs(T[:, :, 2]).max())


def test_the_tangents_are_not_trivially_small():
    """The differences compared above are large: the inputs and the seed really move the robot."""
    _, T = run(params("pm1_interface"), seeds("pm1_interface"))
    assert np.abs(T[-1, :3, 0]).max() > 3e-5  # m per unit λ_0 (measured 5.1e-5)
    assert np.abs(T[-1, :3, 1]).max() > 3e-5  # m per Pa s (measured 5.2e-5)
    assert np.abs(T[-1, 3, 0]).max() > 0.05  # rad per unit λ_0 (measured 0.13)


def test_a_direction_is_unchanged_by_the_others():
    """Each tangent column is its own: direction 1 (seeded by eta1, no input tangents) and
    direction 2 (seeded by m_head, with input tangents) are bit-identical whether integrated alone or beside the
    other directions, and the state does not depend on which directions are carried."""
    p = params("pm1_interface")

    def go(seeds, rows):
        integ = PlantIntegrator(PlantModel(p), np.zeros(6), seeds)
        out = []
        for i in range(10):
            mag = mag_of(magnet_inputs(i * H, 1))
            integ.advance(H, tangent_magnet(mag, input_tangents(i * H)[list(rows)]))
            out.append(integ.T.copy())
        return np.array(out), integ.x
    all4, x4 = go(("", "eta1", "m_head", ""), range(N_TAN))
    one, x1 = go(("eta1",), (1,))
    two, x2 = go(("m_head",), (2,))
    assert np.abs(all4[-1, :, 1]).max() > 0 and np.abs(all4[-1, :, 2]).max() > 0
    assert np.array_equal(all4[:, :, 1], one[:, :, 0]) and np.array_equal(all4[:, :, 2], two[:, :, 0])
    assert np.array_equal(x4, x1) and np.array_equal(x4, x2)


def test_bad_tangent_parameter_is_refused_by_the_integrator():
    with pytest.raises(ValueError, match="tangent direction 2: 'rho1' is not a plant parameter"):
        PlantIntegrator(PlantModel(PlantParams()), np.zeros(6), ("", "", "rho1", ""))


# ----------------------------------------------------------------------------- through the FMU
def _Run(unzip, start):
    """One HelixPlant instance in initialisation mode, ``start`` set (the test leaves it)."""
    return FmuInstance(unzip, start, "plant", initialise=False)


unzip = unzip_fixture("HelixPlant")


@pytest.mark.parametrize("case", ["pm0_interface", "gel_interface"])
def test_fmu_tangents_equal_the_pure_integrator(unzip, case):
    p = params(case)
    sd = seeds(case)
    x, T = run(p, sd)
    start = {"position_mode": p.position_mode, "interface_x": p.interface_point[0],
             "interface_width": p.interface_width, "n_segments": p.n_segments,
             "medium2_model": 1 if p.medium2_model == "gel" else 0,
             **{f"tan{k}_param": sd[k] for k in range(N_TAN)}}
    r = _Run(unzip, start)
    r.fmu.exitInitializationMode()
    assert r.vr["tan1_param"].type == "String" and r.vr["tan0_x"].unit is None
    tan_names = [f"tan{k}_{s}" for k in range(N_TAN) for s in STATE_NAMES]
    state = None
    try:
        for i in range(STEPS):
            t = i * H
            ins = dict(zip(MAGNET, magnet_inputs(t, p.position_mode)))
            d = input_tangents(t)
            ins.update({f"tan{k}_{n}": d[k, j] for k in range(N_TAN) for j, n in enumerate(MAGNET)})
            r.set(ins)
            if i == 25:  # the tangents are part of the FMU state
                state = r.fmu.getFMUstate()
                r.set({n: 7.0 for n in ins if n.startswith("tan")})
                r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
                r.fmu.setFMUstate(state)
                r.set(ins)
            r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            np.testing.assert_array_equal(r.get(STATE_NAMES), x[i + 1])
            got = np.array(r.get(tan_names)).reshape(N_TAN, 6).T
            np.testing.assert_array_equal(got, T[i + 1], err_msg=f"step {i}")
        assert np.abs(T[-1, :, 2]).max() > 0 and np.all(T[-1, :, 3] == 0)
    finally:
        if state is not None:
            r.fmu.freeFMUstate(state)
        r.close()


@pytest.mark.parametrize("value,must", [
    ("rho1", "tan3_param = 'rho1' is a Real parameter of the HelixPlant that its tangents do not "
             "differentiate"),
    ("viscosity", "tan3_param = 'viscosity' is not a Real parameter of the HelixPlant"),
    ("n_segments", "tan3_param = 'n_segments' is not a Real parameter of the HelixPlant"),
])
def test_fmu_refuses_a_bad_tangent_parameter(unzip, value, must):
    r = _Run(unzip, {"tan3_param": value})
    from fmpy.fmi1 import FMICallException
    try:
        r.fmu.exitInitializationMode()
    except FMICallException:
        pass
    errors = [m for status, m in r.messages if status >= 3]  # fmi2Error
    assert any(must in m and "initialisation refused" in m for m in errors), r.messages
    r.fmu.freeInstance()


def run_internal(p: PlantParams, delta: float = 0.0, with_tangents: bool = True):
    """The internal_magnet mode: the magnet (and its input tangents) given once at t = 0 and
    moved by the plant itself, step after step, as the FMU does."""
    integ = PlantIntegrator(PlantModel(p), np.zeros(6), ("", "eta2", "", "") if with_tangents
                            else ("",) * N_TAN)
    d = input_tangents(0.0)
    mag = mag_of(magnet_inputs(0.0, p.position_mode) + delta * d[0])
    tan = tangent_magnet(mag, d) if with_tangents else None
    xs, Ts = [], []
    for _ in range(STEPS):
        integ.advance(H, mag if tan is None else tan)
        mag = mag.advanced(H)
        tan = tan.advanced(H) if tan is not None else None
        xs.append(integ.x.copy())
        Ts.append(integ.T.copy())
    return np.array(xs), np.array(Ts)


def test_internal_magnet_tangents(unzip):
    p = params("pm1_interface")
    x, T = run_internal(p)
    fd = (run_internal(p, 1e-4, False)[0] - run_internal(p, -1e-4, False)[0]) / 2e-4
    err = rel_error(T[:, :, 0], fd)
    print(f"internal magnet, direction 0: max relative deviation {err:.2e}")
    assert err < RTOL
    start = {"position_mode": 1, "interface_x": 0.0, "interface_width": p.interface_width,
             "n_segments": p.n_segments, "internal_magnet": True, "tan1_param": "eta2"}
    r = _Run(unzip, start)
    d = input_tangents(0.0)
    r.set(dict(zip(MAGNET, magnet_inputs(0.0, 1))))
    r.set({f"tan{k}_{n}": d[k, j] for k in range(N_TAN) for j, n in enumerate(MAGNET)})
    r.fmu.exitInitializationMode()
    r.set({f"tan0_{n}": 5.0 for n in MAGNET})  # ignored after initialisation, like the magnet
    tan_names = [f"tan{k}_{s}" for k in range(N_TAN) for s in STATE_NAMES]
    try:
        for i in range(STEPS):
            r.fmu.doStep(currentCommunicationPoint=i * H, communicationStepSize=H)
            np.testing.assert_array_equal(r.get(STATE_NAMES), x[i])
            np.testing.assert_array_equal(np.array(r.get(tan_names)).reshape(N_TAN, 6).T, T[i])
    finally:
        r.close()


def test_active_directions_are_the_seeded_and_the_non_zero_ones():
    """active_directions tests all directions at once: it must give exactly the directions that
    are seeded, or whose state tangent or any magnet-derivative column is non-zero (a NaN
    counts as non-zero: it must reach the kernel and be reported, never be skipped)."""
    integ = PlantIntegrator(PlantModel(params("pm1_one_medium")), np.zeros(6), ("", "eta2", "", "", ""))
    mag = MagnetState(np.array([0.0, 0.0, 0.07]), np.zeros(3), np.array([0.0, 18.89, 0.0]),
                      np.array([-10.0, 0.0, 0.0]))
    assert integ.active_directions(mag) == (1,)  # no magnet columns: only the seeded one
    d = np.zeros((5, 12))
    d[3, 7] = 1e-300  # a moment tangent of direction 3
    assert integ.active_directions(tangent_magnet(mag, d)) == (1, 3)
    integ.T[4, 0] = 2.0  # a state tangent of direction 0
    assert integ.active_directions(tangent_magnet(mag, d)) == (0, 1, 3)
    d[4, 11] = np.nan
    assert integ.active_directions(tangent_magnet(mag, d)) == (0, 1, 3, 4)


def test_step_opts_made_once_per_max_substeps():
    model = PlantModel(params("pm1_one_medium", max_step=2e-3))
    a, b = model.step_opts(50), model.step_opts(7)
    assert model.step_opts(50) is a and a is not b
    assert (a.max_substeps, b.max_substeps, a.max_step, a.rtol) == (50, 7, 2e-3, model.params.rtol)


def test_magnets_without_tangents_share_one_empty_column_array():
    """A MagnetState made without derivative columns has the shared (3, 0) NO_COLUMNS (the
    integrator recognises it without a shape test); a copy of it (a restored state) is
    recognised by its shape."""
    import copy
    from helixcosim.units.plant.helixplant.simulate import NO_COLUMNS
    mag = MagnetState(np.array([0.0, 0.0, 0.07]), np.zeros(3), np.array([0.0, 18.89, 0.0]),
                      np.array([-10.0, 0.0, 0.0]))
    assert mag.d_pos is NO_COLUMNS and mag.d_spin is NO_COLUMNS and NO_COLUMNS.shape == (3, 0)
    assert not NO_COLUMNS.flags.writeable
    integ = PlantIntegrator(PlantModel(params("pm1_one_medium")), np.zeros(6), ("",) * 3)
    for m in (mag, copy.deepcopy(mag)):
        assert integ.active_directions(m) == ()
        assert all(a.shape == (3, 3) and not a.any() for a in integ._magnet_columns(m))
