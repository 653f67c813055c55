"""The plant's loads against hand calculations: gravity, buoyancy and the magnetic
pull and torque, each from the paper's geometry and a textbook formula written out here, never
from the model's own arrays.

The robot (paper Fig. 1a, physics brief §1, §5): a helix of axial length L = 11.7 mm, pitch
λ = 3 mm, centre-line radius R = 0.6 mm and filament radius a = 0.06 mm (resin, 1200 kg/m³),
and a head of the volume of the 1 mm × 1 mm NdFeB disc (a sphere of radius 0.5715 mm,
7500 kg/m³) touching the tail's end; silicone oil of 971 kg/m³.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helixcosim.units.plant.helixplant import PlantModel, PlantParams

L, LAM, R_H, A_F = 11.7e-3, 3.0e-3, 0.6e-3, 0.06e-3
R_HEAD, RHO_HEAD, RHO_TAIL, RHO_OIL, G = 0.5715e-3, 7500.0, 1200.0, 971.0, 9.81
M_HEAD = 6.23e-4           # the head's dipole moment [A m^2], along body e2
MU0 = 4e-7 * math.pi       # [T m / A]


def by_hand():
    """Volume, mass, centre of mass and centre of volume of the robot (body frame: the helix
    axis is e1 from x = 0 to L, the centre line is (λφ/2π, R cos φ, R sin φ))."""
    cos_theta = LAM / math.hypot(LAM, 2 * math.pi * R_H)      # pitch angle: tan θ = 2πR/λ
    contour = L / cos_theta                                   # ℓ = 18.8 mm
    v_tail = math.pi * A_F**2 * contour
    v_head = 4.0 / 3.0 * math.pi * R_HEAD**3
    phi = 2 * math.pi * L / LAM                               # 3.9 turns
    tail = np.array([L / 2, R_H * math.sin(phi) / phi, R_H * (1 - math.cos(phi)) / phi])
    head = np.array([L + R_HEAD, 0.0, 0.0])
    m_tail, m_head = RHO_TAIL * v_tail, RHO_HEAD * v_head
    com = (m_tail * tail + m_head * head) / (m_tail + m_head)
    cov = (v_tail * tail + v_head * head) / (v_tail + v_head)
    return {"volume": v_tail + v_head, "mass": m_tail + m_head, "cov": cov - com, "head": head - com}


def test_the_hand_numbers_are_the_papers_robot():
    h = by_hand()
    assert h["volume"] == pytest.approx(9.94e-10, rel=2e-3)   # 0.994 mm^3, 79 % of it the head
    assert h["mass"] == pytest.approx(6.12e-6, rel=2e-3)      # 6.1 mg, 96 % of it the head
    model = PlantModel(PlantParams())
    assert model.volume == pytest.approx(h["volume"], rel=1e-12)
    assert model.mass == pytest.approx(h["mass"], rel=1e-12)
    # the model's tail centroid is a midpoint sum over 96 segments: the continuous one to 1e-4
    assert np.allclose(model.cov, h["cov"], rtol=0, atol=1e-4 * L)
    assert np.allclose(model.head, h["head"], rtol=0, atol=1e-4 * L)


def load_on(params: PlantParams, x, pm, M) -> np.ndarray:
    """The (F, τ) about the CoM, lab frame, that the plant's velocities balance: M_lab (U, ω)."""
    model = PlantModel(params)
    _, _, info = model.rhs(np.asarray(x, float), np.asarray(pm, float), np.asarray(M, float),
                           np.zeros(3), aux=True)
    v = np.concatenate([info["U"], info["omega"]])
    return model.resistance_matrix(np.asarray(x, float), frame="lab") @ v, info


@pytest.mark.parametrize("euler", [(0.0, 0.0, 0.0), (0.4, 0.3, -0.7), (-1.1, -0.9, 2.0)])
@pytest.mark.parametrize("printed", [False, True])
def test_gravity_and_buoyancy_by_hand(euler, printed):
    """No magnet (M = 0), the robot wholly in the oil: the load is its net weight,
    F = −(m − ρ V) g e_z, with the torque of the buoyancy −ρ V g acting at the centre of
    volume (the weight acts at the CoM); or, with Eq. 5 as printed, the torque of the net
    weight at the centre of volume."""
    h = by_hand()
    params = PlantParams(interface_point=(1.0, 0.0, 0.0), buoyancy_torque_printed=printed)
    alpha, beta, gamma = euler
    Rm = Rotation.from_euler("ZYX", [gamma, beta, alpha]).as_matrix()   # Rz(γ) Ry(β) Rx(α)
    x = [0.01, -0.02, 0.005, alpha, beta, gamma]
    load, info = load_on(params, x, [0.0, 0.0, 0.075], [0.0, 0.0, 0.0])
    net_weight = np.array([0.0, 0.0, -(h["mass"] - RHO_OIL * h["volume"]) * G])
    buoyancy = np.array([0.0, 0.0, RHO_OIL * h["volume"] * G])
    torque = np.cross(Rm @ h["cov"], net_weight if printed else buoyancy)
    assert np.all(info["F_m"] == 0.0) and np.all(info["tau_m"] == 0.0)
    assert load[:3] == pytest.approx(net_weight, rel=1e-9, abs=1e-12 * abs(net_weight[2]))
    tol = 1e-4 * L * abs(net_weight[2] if printed else buoyancy[2])   # the centroid's midpoint sum
    assert np.abs(load[3:] - torque).max() <= tol, (load[3:], torque)
    # the robot sinks (it is 6 times denser than the oil) and pitches its heavy head down
    assert info["U"][2] < 0


def magnet_case(where: str, moment: str):
    """Magnet 75 mm from the head along body y or z with its moment along y or z (the robot at
    rest orientation, so body and lab axes coincide and the head's moment is M_HEAD e_y)."""
    r = 0.075
    e = {"y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
    # offset from the CoM (position_mode 1); the model's head, which is the hand one to 1e-4 L
    # (above), so that the distance is exactly r
    pm = PlantModel(PlantParams()).head + r * e[where]
    return r, pm, 18.89 * e[moment]


@pytest.mark.parametrize("where,moment,force,torque", [
    # coaxial, moments parallel: attraction 3 μ0 M m / (2π r^4), no torque
    ("y", "y", lambda k, r: np.array([0, 2 * k / r**4, 0]), lambda k, r: np.zeros(3)),
    # side by side, moments parallel: repulsion 3 μ0 M m / (4π r^4), no torque
    ("z", "y", lambda k, r: np.array([0, 0, -k / r**4]), lambda k, r: np.zeros(3)),
    # magnet on the y line with its moment along z: B = −μ0 M / (4π r^3) e_z at the head, so
    # τ = m × B = −μ0 M m / (4π r^3) e_x, and F = −3 μ0 M m / (4π r^4) e_z
    ("y", "z", lambda k, r: np.array([0, 0, -k / r**4]), lambda k, r: np.array([-k * r / 3 / r**4, 0, 0])),
])
def test_magnetic_pull_and_torque_by_hand(where, moment, force, torque):
    r, pm, M = magnet_case(where, moment)
    k = 3 * MU0 * 18.89 * M_HEAD / (4 * math.pi)    # 3 μ0 M m / 4π
    params = PlantParams(interface_point=(1.0, 0.0, 0.0), gravity=False)
    load, info = load_on(params, [0.0] * 6, pm, M)
    F, tau = force(k, r), torque(k, r)
    scale = k / r**4
    assert np.abs(info["F_m"] - F).max() <= 1e-9 * scale, (info["F_m"], F)
    assert np.abs(info["tau_m"] - tau).max() <= 1e-9 * scale * r, (info["tau_m"], tau)
    # of the order of the brief's 110-170 µN mean pull at 75 mm (§4): 112 µN side by side,
    # twice that on the moment's line
    assert 100e-6 < np.linalg.norm(F) < 250e-6
    # and the whole load about the CoM adds the force's moment about the head's lever arm
    lever = by_hand()["head"]
    assert np.abs(load[:3] - F).max() <= 1e-9 * scale
    assert np.abs(load[3:] - (tau + np.cross(lever, F))).max() <= 1e-4 * L * scale
