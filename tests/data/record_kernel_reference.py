"""Record the plant kernels' trajectories, sensitivities, right-hand sides and Jacobians for the
configurations of :data:`CONFIGS` into ``kernel_reference.npz`` (next to this file).

The stored file was recorded with the numba kernels (the reference implementation of the port
to C, issue 12) before they were deleted.  Issue 14 replaced the gel model: its two gel
configurations were dropped from the file, and so were the columns of the removed parameter
k_gel (S[..., 7], J[..., 19]), which were exactly zero in every remaining configuration; ``tests/test_kernels_reference.py`` checks the
compiled kernels against it to 1e-12 relative.  Rerunning this script records whatever kernels
are installed, so only rerun it on purpose (a changed model), and say so in the commit.

    python tests/data/record_kernel_reference.py
"""
from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path

import numpy as np

from helixcosim.units.plant.helixplant import (PLANT_PARAMS, SENS_PARAMS, HelixGeometry, PlantIntegrator,
                                               PlantModel, PlantParams, axial_magnet, radial_magnet,
                                               seeded_magnet)

OUT = Path(__file__).with_name("kernel_reference.npz")
H, STEPS = 0.01, 60  # communication step [s] and steps recorded (0.6 s)


#: the geometry the reference was recorded with: the head behind the tail's start (the default
#: until issue 14 moved it to the leading end); pinned so that the stored data stays the reference
OLD_GEOMETRY = HelixGeometry(head_position=-0.5715e-3)


def _params(name: str) -> tuple[PlantParams, dict]:
    """The plant parameters and the magnet of one configuration (``magnet``: kind and kwargs)."""
    P = functools.partial(PlantParams, geometry=OLD_GEOMETRY)  # noqa: N806
    radial = {"kind": "radial", "f": 3.0, "p": 0.075, "moment": 12.6, "offset_mode": True}
    if name == "lighthill_oil":
        return P(eta1=5.0, eta2=5.0), radial
    if name == "gray_hancock_oil":
        return P(drag_model="gray_hancock", eta1=5.0, eta2=5.0), radial
    if name == "interface":  # the robot straddles the plane for the whole run
        return P(eta1=5.0, eta2=20.0, rho2=1050.0, interface_point=(0.002, 0.0, 0.0),
                           interface_width=2e-4), {**radial, "f": 5.0}
    if name == "left_handed":
        geom = dataclasses.replace(OLD_GEOMETRY, handedness=-1)
        return P(geometry=geom, eta1=5.0, eta2=10.0), {**radial, "f": -4.0}
    if name == "absolute_axial":  # position_mode 0: a magnet behind the robot on its axis, moving
        return (P(position_mode=0, eta1=5.0, eta2=5.0, buoyancy_torque_printed=True),
                {"kind": "axial", "f": 3.0, "p": 0.06, "moment": 12.6, "speed": 1e-3,
                 "offset_mode": False})
    if name == "no_force_sharp":  # magnetic torque only, a sharp interface
        return (P(magnetic_force=False, eta1=2.0, eta2=8.0, interface_width=0.0,
                            interface_point=(0.003, 0.0, 0.0), n_segments=40), radial)
    raise KeyError(name)


CONFIGS = ("lighthill_oil", "gray_hancock_oil", "interface", "left_handed", "absolute_axial",
           "no_force_sharp")


def magnet(spec: dict):
    kw = {k: v for k, v in spec.items() if k != "kind"}
    return (radial_magnet if spec["kind"] == "radial" else axial_magnet)(**kw)


def record(name: str) -> dict[str, np.ndarray]:
    params, mspec = _params(name)
    model = PlantModel(params)
    mag = magnet(mspec)
    x0 = np.array([0.0, 0.0, 0.0, 0.05, 0.02, -0.03])
    # the eight recorded columns S, one tangent direction each (SENS_PARAMS order): f, p and
    # moment through the magnet's own tangent columns, the plant parameters as seeds
    integ = PlantIntegrator(model, x0, [q if q in PLANT_PARAMS else "" for q in SENS_PARAMS])
    mag = seeded_magnet(mag, SENS_PARAMS)
    xs, Ss = [integ.x.copy()], [integ.T.copy()]
    gs, Js, auxs = [], [], []
    for k in range(STEPS):
        m = mag.advanced(k * H)
        g, J, info = model.rhs(integ.x, m.pos, m.moment, m.spin, jac=True, aux=True)
        gs.append(g)
        Js.append(J)
        auxs.append(np.concatenate([np.ravel(info[key]) for key in AUX_KEYS]))
        integ.advance(H, m)
        xs.append(integ.x.copy())
        Ss.append(integ.T.copy())
    R_body = model.resistance_matrix(xs[STEPS // 2], frame="body")
    return {f"{name}/x": np.array(xs), f"{name}/S": np.array(Ss), f"{name}/g": np.array(gs),
            f"{name}/J": np.array(Js), f"{name}/aux": np.array(auxs), f"{name}/R_body": R_body}


#: the diagnostic outputs of PlantModel.rhs(aux=True) recorded, in order
AUX_KEYS = ("U", "omega", "B", "F_m", "tau_m", "axis", "tail_fraction", "head_sigma", "dB_dd",
            "dB_dM", "head_velocity")


def main() -> int:
    data: dict[str, np.ndarray] = {}
    for name in CONFIGS:
        data.update(record(name))
        print(f"{name}: x(end) = {data[name + '/x'][-1]}", file=sys.stderr)
    np.savez_compressed(OUT, configs=np.array(CONFIGS), h=H, steps=STEPS, **data)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
