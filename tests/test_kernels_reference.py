"""The compiled C kernels against the numba kernels they replaced.

``tests/data/kernel_reference.npz`` holds, for six configurations (both drag-coefficient
models, an interface the robot straddles, a left-handed helix, the absolute magnet position
with a moving magnet and Eq. 5 as printed, torque only with a sharp interface), 60
communication steps of the state x and the sensitivities S for all eight parameters, the right-hand side, its Jacobian J = dg/dz, the diagnostics and the body-frame
resistance matrix, recorded with the numba kernels before they were deleted
(``tests/data/record_kernel_reference.py``).  The compiled kernels must equal them to 1e-12
relative (each array against its largest entry).  The gel's configurations were dropped when
issue 14 replaced the gel model (tests/test_gel.py and the Jacobian tests cover the new one).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).with_name("data")
_spec = importlib.util.spec_from_file_location("record_kernel_reference", DATA / "record_kernel_reference.py")
REC = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(REC)
REF = np.load(DATA / "kernel_reference.npz")


def test_the_reference_covers_the_configurations_the_issue_names():
    configs = [str(c) for c in REF["configs"]]
    assert configs == list(REC.CONFIGS) and len(configs) >= 6
    for name in configs:
        assert REF[f"{name}/S"].shape == (REC.STEPS + 1, 6, 8)
        assert np.abs(REF[f"{name}/S"][-1]).max() > 0  # sensitivities really were integrated
    # the interface runs exercise the unsaturated media path: the robot straddles the
    # plane, so the fraction of the tail in medium 2 is strictly between 0 and 1 throughout
    tail = 3 * 6  # after U, omega, B, F_m, tau_m, axis (3 each)
    assert REC.AUX_KEYS.index("tail_fraction") == 6
    for name in ("interface", "no_force_sharp"):
        frac = REF[f"{name}/aux"][:, tail]
        assert np.all((frac > 0.05) & (frac < 0.95)), name


@pytest.mark.parametrize("name", REC.CONFIGS)
def test_compiled_kernels_equal_the_numba_reference(name):
    new = REC.record(name)
    for key, got in new.items():
        ref = REF[key]
        assert got.shape == ref.shape, key
        scale = float(np.abs(ref).max())
        assert scale > 0, key
        err = float(np.abs(got - ref).max()) / scale
        assert err <= 1e-12, f"{key}: relative difference {err:.3e}"


def test_small_kernels_return_their_own_arrays_and_name_a_bad_argument():
    """rodrigues, rotation, stalled and reynolds pass their arguments through per-thread scratch
    buffers: a result must never be the scratch itself (a later call would overwrite it), any
    shape of the right number of values is accepted, and a wrong size is named."""
    from helixcosim.units.plant.helixplant import kernels as K
    R1 = K.rodrigues([0.1, 0.2, 0.3])
    keep = R1.copy()
    R2 = K.rodrigues(np.array([[1.0], [0.0], [0.0]]))
    assert np.array_equal(R1, keep) and not np.array_equal(R1, R2)
    (Ra, dRa), (Rb, _) = K.rotation(0.1, 0.2, 0.3, True), K.rotation(0.0, 0.0, 0.0, False)
    assert np.array_equal(Rb, np.eye(3)) and not np.array_equal(Ra, Rb) and dRa.any()
    x = np.arange(6.0)
    assert K.stalled(x, x.copy(), [0.0, 1.0, 0.0]) and not K.stalled(x, x + 1e-300, [0.0, 1.0, 0.0])
    assert not K.stalled(x, x, np.zeros(3))
    with pytest.raises(ValueError, match="x_after must have 6 elements"):
        K.stalled(x, x[:5], [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="phi must have 3 elements"):
        K.rodrigues([1.0, 2.0])


def test_cross_is_the_same_arithmetic_for_arrays_and_sequences():
    """kernels.cross computes float64 arrays with Python floats: the same IEEE products and
    differences as numpy's scalars, so the bits equal those of the componentwise formula."""
    from helixcosim.units.plant.helixplant import kernels as K
    rng = np.random.default_rng(11)
    for a, b in [rng.normal(size=(2, 3)) * 10.0 ** rng.integers(-150, 150, size=(2, 3))
                 for _ in range(200)] + [(np.array([0.0, -0.0, np.inf]), np.array([np.nan, 1.0, -2.0]))]:
        ref = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
        got = K.cross(a, b)
        assert got.tobytes() == ref.tobytes() or (np.isnan(ref) == np.isnan(got)).all() and \
            np.array_equal(got[~np.isnan(ref)], ref[~np.isnan(ref)])
        assert np.array_equal(K.cross(list(a), tuple(b)), got, equal_nan=True)
