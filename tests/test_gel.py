"""The gel model: independent of the reference point, calibrated at 2 Hz, predicting 3 Hz."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from helixcosim.units.plant.helixplant import kernels as K
from helixcosim.units.plant.helixplant.drag import head_matrices, segment_matrices
from helixcosim.units.plant.helixplant.gel import calibrate_gel_modulus, gel_speed_ratio
from helixcosim.units.plant.helixplant.model import E_GEL_CALIBRATED, PlantModel, PlantParams

# a straddled, oblique interface: segments in both media, the head in the gel
GEL = PlantParams(medium2_model="gel", interface_point=(0.003, 0.0, 0.0),
                  interface_normal=(1.0, 0.3, -0.2), interface_width=5e-4)
X = np.array([0.0, 2e-4, -1e-4, 0.4, 0.15, -0.3])


def arrays_about(model: PlantModel, delta: np.ndarray) -> K.ModelArrays:
    """The model's arrays with the reference point moved from the CoM to CoM + delta (body
    frame): every position is re-expressed about the new point, nothing else changes."""
    disc = replace(model.disc, points=model.disc.points - delta, head=model.disc.head - delta)
    G = segment_matrices(disc, model.ct, model.cn)
    pr = np.array(model.arrays[2])
    pr[K.PR_SAT] = 1e9  # never take the saturated shortcut (its radius is about the CoM)
    return K.ModelArrays((model.theta, model.arrays[1], pr, disc.points, G.reshape(len(G), 36),
                          G.sum(axis=0), head_matrices(disc, model.params.geometry.head_radius),
                          disc.head, model.cov - delta, model.e_m, model.axis_point - delta,
                          model.n_if, model.gvec, np.zeros((2, 6, 6))))


def shift(delta: np.ndarray) -> np.ndarray:
    """T with (twist about the CoM) = T (twist about CoM + delta); wrenches map by Tᵀ."""
    T = np.eye(6)
    T[:3, 3:] = K.skew(delta)
    return T


@pytest.mark.parametrize("spin", [12.566, -30.0, 0.2])  # 2 Hz, backwards, below the floor
@pytest.mark.parametrize("delta", [(4e-3, 0.0, 0.0), (-2e-3, 1e-3, 3e-3)])
def test_gel_resistance_is_the_same_motion_about_two_reference_points(spin, delta):
    """The same rigid motion, described about the CoM and about another point of the body,
    meets the same force and torque: M' = Tᵀ M T.  The spin that the Kelvin-Voigt part leaves
    out is the rotation about the helix axis, a line of the body, not about the reference
    point, so the model passes; scaling the translational block of the matrix about the CoM
    (the former k_gel model) fails by far more than the tolerance."""
    model = PlantModel(GEL)
    delta = np.array(delta)
    R = K.rotation(X[3], X[4], X[5], False)[0]
    x_new = X.copy()
    x_new[:3] += R @ delta  # the new reference point, in the lab
    M = K.resistance_body(X, spin, model.arrays)
    M_new = K.resistance_body(x_new, spin, arrays_about(model, delta))
    T = shift(delta)
    L = model.params.geometry.length
    d = np.array([1, 1, 1, 1 / L, 1 / L, 1 / L])  # consistent units
    err = np.abs(d[:, None] * (M_new - T.T @ M @ T) * d[None, :]).max()
    scale = np.abs(d[:, None] * M_new * d[None, :]).max()
    assert err <= 1e-12 * scale, err / scale

    # the former model: eta (k P + Q) in the gel, P the translational block about the point
    def k_model(x, arrays, k=5.0):
        flags = np.zeros(K.N_FLAGS, dtype=np.int64)  # Newtonian, eta1 = 0, eta2 = 1: the
        theta = np.array([0.0, 1.0, 0.0, 0.0, 1.0])  # medium-2 part per unit viscosity
        W2 = K.resistance_body(x, 0.0, K.ModelArrays((theta, flags) + tuple(arrays[2:])))
        W2[:3, :3] *= k
        return W2

    old, old_new = k_model(X, model.arrays), k_model(x_new, arrays_about(model, delta))
    old_err = np.abs(d[:, None] * (old_new - T.T @ old @ T) * d[None, :]).max()
    assert old_err > 1e-3 * np.abs(d[:, None] * old_new * d[None, :]).max()


def test_gel_rhs_is_independent_of_the_reference_point():
    """The whole balance: with the magnet's wrench the robot moves the same way described
    about the CoM and about a point 4 mm along its axis (lab velocities of one body point)."""
    model = PlantModel(replace(GEL, gravity=False, magnetic_force=False))
    delta = np.array([4e-3, 0.5e-3, 0.0])
    pm, M, Om = np.array([0.0, 0.0, 0.07]), np.array([0.0, 18.89, 0.0]), np.array([-4 * np.pi, 0, 0])
    _, _, info = model.rhs(X, pm, M, Om, aux=True)
    spin = float(info["omega"] @ info["axis"])
    R = K.rotation(X[3], X[4], X[5], False)[0]
    # the wrench about the CoM (magnetic torque only), the same wrench about CoM + delta
    w = np.concatenate([np.zeros(3), R.T @ info["tau_m"]])
    T = shift(delta)
    x_new = X.copy()
    x_new[:3] += R @ delta
    v = np.linalg.solve(K.resistance_body(X, spin, model.arrays), w)
    v_new = np.linalg.solve(K.resistance_body(x_new, spin, arrays_about(model, delta)), T.T @ w)
    assert v[3] == pytest.approx(spin, rel=1e-9)  # the kernel's own fixed point
    assert np.allclose(T @ v_new, v, rtol=1e-9, atol=1e-12 * np.abs(v).max())
    assert np.allclose(R @ v[:3], info["U"], rtol=1e-9, atol=1e-15)


def test_gel_is_newtonian_without_elasticity():
    """E = 0: the gel is a Newtonian fluid of viscosity eta_gel, the matrix eta_gel W."""
    model = PlantModel(replace(GEL, E_gel=0.0, interface_point=(-1.0, 0.0, 0.0)))
    M = model.resistance_matrix(X, 7.0, frame="body")
    assert np.allclose(M, GEL.eta_gel * (model.W_tail + model.W_head), rtol=1e-13,
                       atol=1e-13 * np.abs(M).max())


def test_gel_modulus_is_calibrated_on_the_2hz_slowdown():
    """Fig. 7: 2.5 -> 0.5 mm/s from the oil into the gel at 2 Hz, p = 82 mm (ratio 0.20).  The
    calibration finds E, and the default is that E: it gives the ratio 0.20 to 0.5 %."""
    cal = calibrate_gel_modulus(0.2, 2.0, 0.082, PlantParams(eta1=5.0, eta_gel=4.39))
    assert cal["E_gel"] == pytest.approx(E_GEL_CALIBRATED, rel=1e-3)
    assert cal["ratio"] == pytest.approx(0.2, rel=1e-3)
    default = gel_speed_ratio(PlantParams(eta1=5.0, eta_gel=4.39), 2.0, 0.082)
    assert default["ratio"] == pytest.approx(0.2, rel=5e-3)
    # the oil speed is the model's own (not fitted): below step-out, about 0.7 mm per turn
    assert 0.5e-3 < default["speed_oil"] / 2.0 < 1.0e-3


def test_gel_predicts_the_3hz_slowdown():
    """Calibrated at 2 Hz only, the model predicts the 3 Hz ratio: the paper measured
    2.71 -> 0.75 mm/s (0.28).  With the gel's viscosity at 3 Hz interpolated between the
    paper's 4.39 Pa s (2 Hz) and 0.77 Pa s (25 Hz), 3.32 Pa s, as scenario fig8 uses; the former
    model gave 0.20 at every frequency.  The ratio rises with the frequency (E/(3 omega) falls)."""
    pred = gel_speed_ratio(PlantParams(eta1=5.0, eta_gel=3.32), 3.0, 0.075)
    assert abs(pred["ratio"] / 0.28 - 1) <= 0.2, pred
    same_eta = gel_speed_ratio(PlantParams(eta1=5.0, eta_gel=4.39), 3.0, 0.075)
    assert same_eta["ratio"] > 0.2 * 1.2  # frequency alone raises it


def test_gel_spin_fixed_point_where_the_spin_feeds_back_on_itself():
    """Found by reproduce (fig8's open-loop check, the robot pulled to 17 mm of the magnet):
    here v3(s) ~ s over 0.7-15.8 rad/s (dh/ds ~ 0.002), so Newton from the field's rate
    wandered; the bracketed search finds the root, and the balance is self-consistent."""
    x = np.array([0.066655029045434841, 0.014390446440230881, 0.083436878947277929,
                  561.94857979283074, 0.71154994483726186, 5.1572086199075136])
    pm = np.array([0.061784897846027628, 0.0, 0.074999999999999997])
    M = np.array([0.0, -8.0485930708516484, -17.089536259941021])
    Om = np.array([-18.849555921538759, 0.0, 0.0])
    model = PlantModel(PlantParams(eta1=5.0, medium2_model="gel", eta_gel=3.32,
                                   interface_point=(0.048, 0.0, 0.0), position_mode=0))
    g, J, info = model.rhs(x, pm, M, Om, jac=True, aux=True)
    spin = float(info["omega"] @ info["axis"])
    free = PlantModel(replace(model.params, E_gel=0.0))  # the same load, read back
    _, _, load = free.rhs(x, pm, M, Om, aux=True)
    R = info["R"]
    w = np.linalg.solve(model.resistance_matrix(x, spin, frame="lab"),
                        np.concatenate([load["F_m"] + (model.mass - model.params.rho2 * model.volume)
                                        * np.array([0, 0, -model.params.g]),
                                        load["tau_m"] + np.cross(R @ model.head, load["F_m"])
                                        + np.cross(R @ model.cov, -model.params.rho2 * model.volume
                                                   * np.array([0, 0, -model.params.g]))]))
    assert w[3:] @ R[:, 0] == pytest.approx(spin, rel=1e-8)
    assert np.all(np.isfinite(J))
