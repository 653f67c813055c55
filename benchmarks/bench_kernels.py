"""Benchmark: the plant's compiled C kernels, µs per right-hand side (with and without
the Jacobian) and per RK4 substep of [x, S] with 4 sensitivities, and the real-time factor of
20 s of Fig. 2 swimming; optionally side by side with the numba kernels they replaced.

The numba kernels are not part of the project any more; ``--numba-rev REV`` takes their source
from the git history (``units/plant/helixplant/kernels.py`` at REV, e.g. the commit before
the port) into a temporary folder and runs it beside the C kernels, on the same model arrays, in
this process (numba must be installed: ``pip install numba``; its compile time is excluded).

Usage: python benchmarks/bench_kernels.py [--numba-rev REV] [--repeat 5] [--json FILE]
"""
from __future__ import annotations

import argparse
import importlib.util
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from helixcosim.units.plant.helixplant import PlantModel, PlantParams, radial_magnet
from helixcosim.units.plant.helixplant import kernels as C
from helixcosim.cosim.fileio import write_json

ROOT = Path(__file__).resolve().parents[1]


def numba_kernels(rev: str):
    """The numba kernels module at git revision ``rev`` (imported from a temporary copy)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:units/plant/helixplant/kernels.py"],
                         check=True, capture_output=True, text=True).stdout
    folder = Path(tempfile.mkdtemp(prefix="bench_numba_kernels_"))
    path = folder / "numba_kernels.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("numba_kernels", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def time_rhs(K, ma, x, mag, want_jac: bool, n: int) -> float:
    g, J, aux = np.empty(6), np.zeros((6, C.NZ)), np.zeros(C.N_AUX)
    args = (np.ascontiguousarray(mag.pos, float), np.ascontiguousarray(mag.moment, float),
            np.ascontiguousarray(mag.spin, float))
    K.rhs(x, *args, ma, want_jac, False, g, J, aux)  # warm-up (numba: compile)
    t0 = time.perf_counter()
    for _ in range(n):
        K.rhs(x, *args, ma, want_jac, False, g, J, aux)
    return (time.perf_counter() - t0) / n * 1e6


def time_advance(K, ma, mag, k: int, n_sub: int, dt: float) -> float:
    sens = tuple(np.array(v, dtype=np.int64) for v in ([0, 1], [0, 1], [15, 16], [2, 3])[: 4])
    if k == 0:
        sens = tuple(np.zeros(0, dtype=np.int64) for _ in range(4))
    c = lambda a: np.ascontiguousarray(a, float)  # noqa: E731
    args = (c(mag.pos), c(mag.vel), c(mag.moment), c(mag.spin), c(mag.d_pos), c(mag.d_vel),
            c(mag.d_moment), c(mag.d_spin), sens, ma)
    K.advance(np.zeros(6), np.zeros((6, k)), 2, dt, *args)  # warm-up
    x, S = np.zeros(6), np.zeros((6, k))
    t0 = time.perf_counter()
    st, done = K.advance(x, S, n_sub, dt, *args)
    wall = time.perf_counter() - t0
    assert st == 0 and done == n_sub, (st, done)
    return wall / n_sub * 1e6


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--numba-rev", default=None, help="git revision with the numba kernels to compare")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions, best kept (default 5)")
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    impls = {"C (ctypes)": C}
    if args.numba_rev:
        impls["numba"] = numba_kernels(args.numba_rev)
    model = PlantModel(PlantParams(eta1=5.0, eta2=10.0, position_mode=1))
    mag = radial_magnet(5.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    x = np.array([0.0, 1e-4, -1e-4, 0.3, 0.02, -0.01])
    # 20 s at 5 Hz, h = 0.01 s, max_step 5 ms: 4000 substeps; with f, p, eta1, eta2
    cases = {"rhs [us]": lambda K, ma: time_rhs(K, ma, x, mag, False, 20000),
             "rhs + Jacobian [us]": lambda K, ma: time_rhs(K, ma, x, mag, True, 20000),
             "RK4 substep nominal [us]": lambda K, ma: time_advance(K, ma, mag, 0, 4000, 5e-3),
             "RK4 substep 4 sens [us]": lambda K, ma: time_advance(K, ma, mag, 4, 4000, 5e-3)}
    best = {i: {c: np.inf for c in cases} for i in impls}
    for _ in range(args.repeat):  # interleaved: both see the same machine state
        for iname, K in impls.items():
            ma = model.arrays if K is C else tuple(model.arrays)
            for cname, f in cases.items():
                best[iname][cname] = min(best[iname][cname], f(K, ma))
    out = {"python": platform.python_version(), "machine": platform.machine(), "us": best}
    print(f"{'case':28s}" + "".join(f"{i:>14s}" for i in impls))
    for cname in cases:
        print(f"{cname:28s}" + "".join(f"{best[i][cname]:14.2f}" for i in impls))
    for cname in ("RK4 substep nominal [us]", "RK4 substep 4 sens [us]"):
        # the plant alone, 20 s at max_step 5 ms = 4000 substeps
        rtf = {i: 20.0 / (4000 * best[i][cname] * 1e-6) for i in impls}
        out[f"realtime_factor {cname.split(' [')[0]}"] = rtf
        print(f"real-time factor, {cname.split(' [')[0]:22s}" + "".join(f"{rtf[i]:14.0f}" for i in impls))
    if "numba" in impls:
        out["ratio_numba_to_C"] = {c: best["numba"][c] / best["C (ctypes)"][c] for c in cases}
        print("numba / C:" + " ".join(f"{c.split(' [')[0]} {r:.2f}" for c, r in out["ratio_numba_to_C"].items()))
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
