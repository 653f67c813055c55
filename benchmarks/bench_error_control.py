"""Benchmark: the plant's error-controlled RK4 vs the former fixed policy, side by side.

Each built-in scenario is run in process twice, interleaved (best of ``--repeat``): with the default
tolerances, and with ``rtol = atol = atol_angle = 1e30`` (no step is ever refined: the fixed
ceil(h / max_step) substeps of before, with the same kernel).  Reports the wall times, their ratio
(target <= 1.1 for fig2), the largest relative deviation of any recorded plant state between the two
(<= 1e-6 where the fixed policy was accurate) and the largest substep count of the controlled run.

Also the plant's kernel alone, side by side on fig2's magnet (5 Hz, 75 mm, ideal radial control,
h = 10 ms, 3000 steps): ``hp_step`` (the error-controlled step: RK4 with the FSAL and step-doubling
estimates, the contact test) against ``hp_advance`` (the former fixed-step RK4 with the same two
substeps), with and without two tangent directions.  The former policy also evaluated the state
Jacobian once per step for its eigenvalue check, which this does not count.  The whole-process
figure (``helixcosim run fig2`` through the FMUs, this version against the one before the error
control) is quoted in the README.

Usage: python benchmarks/bench_error_control.py [--scenarios fig2,fig5,fig8,line] [--repeat 3] [--kernel-only]
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import load_scenario

STATES = ("x", "y", "z", "alpha", "beta", "gamma")
LOOSE = {"rtol": 1e30, "atol": 1e30, "atol_angle": 1e30}


def with_plant(sc, extra: dict):
    comps = dict(sc.components)
    for name, c in comps.items():
        if c.fmu == "HelixPlant":
            comps[name] = replace(c, parameters={**c.parameters, **extra})
            plant = name
    outs = tuple(f"{plant}.{s}" for s in STATES) + (f"{plant}.substeps",)
    return replace(sc, components=comps, outputs=replace(sc.outputs, variables=outs)), plant


def run(sc) -> tuple[float, dict]:
    t0 = time.perf_counter()
    res = run_scenario(sc, inprocess=True)
    return time.perf_counter() - t0, res


def kernel(repeat: int) -> dict:
    """Microseconds per communication step of hp_step and hp_advance on fig2's magnet."""
    from helixcosim.units.glue.tangents import N_TAN
    from helixcosim.units.plant import helixplant as P
    h, n = 0.01, 3000
    magnet = P.radial_magnet(5.0, 0.075, 18.89, offset_mode=True)
    mags = [magnet.advanced(i * h, derivatives=False) for i in range(n)]  # no input tangents
    model = P.PlantModel(P.PlantParams())
    out = {}
    for label, seeds in (("no tangents", ("",) * N_TAN), ("2 tangents", ("eta1", "m_head", "", ""))):
        best = {"step": np.inf, "advance": np.inf}
        for _ in range(repeat):
            for how in ("step", "advance"):
                integ = P.PlantIntegrator(model, np.zeros(6), seeds)
                t0 = time.perf_counter()
                for m in mags:
                    if how == "step":
                        integ.step(h, m)
                    else:
                        integ.advance(h, m, 2)
                best[how] = min(best[how], (time.perf_counter() - t0) / n * 1e6)
        out[label] = {**best, "ratio": best["step"] / best["advance"]}
        print(f"kernel, {label}: hp_step {best['step']:.1f} us/step, hp_advance {best['advance']:.1f} "
              f"us/step, ratio {best['step'] / best['advance']:.2f} (Python binding included)", flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="fig2,fig5,fig8,line")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--kernel-only", action="store_true")
    args = ap.parse_args(argv)
    out = {"kernel": kernel(args.repeat)}
    if args.kernel_only:
        return out
    for name in args.scenarios.split(","):
        base = load_scenario(name)
        ctl, plant = with_plant(base, {})
        fix, _ = with_plant(base, LOOSE)
        best = {"controlled": np.inf, "fixed": np.inf}
        for _ in range(args.repeat):
            tc, rc = run(ctl)
            tf, rf = run(fix)
            best["controlled"] = min(best["controlled"], tc)
            best["fixed"] = min(best["fixed"], tf)
        dev = 0.0
        for s in STATES:
            a, b = np.asarray(rc.columns[f"{plant}.{s}"]), np.asarray(rf.columns[f"{plant}.{s}"])
            n = min(len(a), len(b))
            scale = max(np.abs(b[:n]).max(), 1e-12)
            dev = max(dev, float(np.abs(a[:n] - b[:n]).max() / scale))
        subs = int(np.max(rc.columns[f"{plant}.substeps"]))
        out[name] = {"controlled_s": best["controlled"], "fixed_s": best["fixed"],
                     "ratio": best["controlled"] / best["fixed"], "max_rel_dev": dev, "max_substeps": subs,
                     "complete": (rc.complete, rf.complete)}
        print(f"{name}: controlled {best['controlled']:.3f} s, fixed {best['fixed']:.3f} s, ratio "
              f"{best['controlled'] / best['fixed']:.3f}; largest relative state deviation {dev:.3g}; "
              f"most substeps {subs}; complete {rc.complete}/{rf.complete}", flush=True)
    return out


if __name__ == "__main__":
    main()
