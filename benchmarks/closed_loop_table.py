"""The README's closed-loop table, measured: every built-in path scenario, controller and tracker
seed, closed loop beside its open-loop twin, with each run's outcome (a run that reached the magnet
or left the Stokes regime is scored only up to that event, and the table says so).

    python benchmarks/closed_loop_table.py [--stop 60] [--seeds 1,2,7] [--jobs 2] [--mpc]

Prints a Markdown table (RMS distance to the path's nearest point, open / closed ratio) and, with
``--json FILE``, writes every metric.  Not a timed benchmark: the figures are the physics.
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor


def _one(job):
    spec, controller, seed, stop = job
    from helixcosim.control.closedloop import closed_and_open
    closed, open_, m = closed_and_open(spec, controller, stop, overrides={"tracker.seed": seed})
    keep = ("rms_error", "rms_error_gel", "max_error")
    return job, {
        "closed": {k: m["closed"].get(k) for k in keep}, "open": {k: m["open"].get(k) for k in keep},
        "rms_ratio": m.get("rms_ratio"), "rms_ratio_gel": m.get("rms_ratio_gel"),
        "comparable": m.get("comparable"), "until": m.get("rms_ratio_until"), "note": m.get("ratio_note"),
        "open_outcome": open_.outcome, "open_valid": open_.valid, "open_end": float(open_.columns["time"][-1]),
        "closed_outcome": closed.outcome, "closed_valid": closed.valid,
        "until_event": {k: {q: v.get(q) for q in keep} for k, v in (m.get("until_event") or {}).items()},
    }


def _mm(v):
    return "-" if v is None else f"{1e3 * v:.3g}"


def _x(v):
    return "-" if v is None else f"{v:.3g}x"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=60.0, help="simulated time per run [s]")
    ap.add_argument("--seeds", default="1,2,7", help="tracker seeds")
    ap.add_argument("--specs", default="line,curve,turn", help="scenarios")
    ap.add_argument("--controllers", default="pid,lqr", help="controllers")
    ap.add_argument("--mpc", action="store_true", help="also the MPC (slow)")
    ap.add_argument("--jobs", type=int, default=2, help="processes")
    ap.add_argument("--json", help="write every metric here")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    ctrls = a.controllers.split(",") + (["mpc"] if a.mpc else [])
    jobs = [(spec, c, seed, a.stop) for spec in a.specs.split(",") for c in ctrls for seed in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = dict(ex.map(_one, jobs))
    print(f"{a.stop:g} s, tracker seeds {', '.join(map(str, seeds))}; RMS distance to the path [mm]\n")
    print("| scenario | controller | seed | open RMS | closed RMS | ratio | gel: open / closed, ratio | open loop's outcome |")
    print("|---|---|---|---|---|---|---|---|")
    for (spec, c, seed, _), r in res.items():
        o, cl = r["open"], r["closed"]
        if r["until"] is not None:  # scored up to the event: the metrics of that window
            o, cl = r["until_event"]["open"], r["until_event"]["closed"]
        gel = (f"{_mm(o['rms_error_gel'])} / {_mm(cl['rms_error_gel'])}, {_x(r['rms_ratio_gel'])}"
               if spec == "line" else "-")
        out = r["open_outcome"] + ("" if r["open_valid"] else ", invalid") + f" (ends {r['open_end']:.4g} s)"
        ratio = _x(r["rms_ratio"]) + ("" if r["until"] is None else f" up to {r['until']:.4g} s")
        print(f"| {spec} | {c} | {seed} | {_mm(o['rms_error'])} | {_mm(cl['rms_error'])} | {ratio} | {gel} | {out} |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump([{"scenario": s, "controller": c, "seed": sd, "stop": st, **r}
                       for (s, c, sd, st), r in res.items()], fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
