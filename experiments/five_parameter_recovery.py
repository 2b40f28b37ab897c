"""Five-parameter recovery: stretch (warp, weft), shear and bending (warp, weft) of three
fabrics from synthetic measurements of the standard tests.

For each fabric (cotton, denim, silk by default) this script simulates what a lab would
measure (`fitting.examples.synthetic_measurements`: warp and weft tensile records and a
bias-extension record with 0.5 % force noise, a scan of the bias specimen with 1 mm noise,
warp and weft cantilever scans with 0.5 mm noise and 1 % stray points, a Cusick shadow with
1 mm noise whose folds formed from another seed than the fit's), then fits all five from a
start 2–3× off in every parameter (`fitting.examples.fit_five`: the membrane from the
forces, the bending from the strips, then all five jointly to every measurement) and
reports each parameter's error and z-score (error / reported standard error).

Issue 16's goal: every parameter within 5 %, each within 2 standard errors.

The measurements are simulated on the meshes the fit uses (the same resolution): this
measures the fit and its uncertainty, not the discretisation error.

Outputs (written atomically): five_parameter_recovery.md and .json in --out.

    .venv/bin/python experiments/five_parameter_recovery.py      # ~6 min per fabric on 2 cores
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import clothjax as cj
from fitting.examples import FIVE, as_measurements, fit_five, synthetic_measurements
from provenance import source_fingerprint, write_text  # experiments/provenance.py

START_FACTORS = {"stretch_warp": 2.5, "stretch_weft": 1 / 2.0, "shear": 3.0, "bend_warp": 1 / 2.5, "bend_weft": 2.0}
"""How far off each parameter starts (×)."""


def true_values(fabric: cj.Fabric) -> dict:
    s, b = np.asarray(fabric.stretch), np.asarray(fabric.bend)
    return {"stretch_warp": s[0], "stretch_weft": s[1], "shear": float(fabric.shear), "bend_warp": b[0],
            "bend_weft": b[1]}


def start_fabric(fabric: cj.Fabric) -> cj.Fabric:
    f = START_FACTORS
    return fabric.replace(stretch=fabric.stretch * np.array([f["stretch_warp"], f["stretch_weft"]]),
                          shear=fabric.shear * f["shear"], bend=fabric.bend * np.array([f["bend_warp"], f["bend_weft"]]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fabrics", default="cotton,denim,silk")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.fabrics.split(","):
        fabric = cj.named_fabrics()[name]
        t0 = time.perf_counter()
        measurements = as_measurements(synthetic_measurements(fabric, args.seed))
        t1 = time.perf_counter()
        result = fit_five(measurements, start_fabric(fabric),
                          stage=lambda i, text: print(f"{name}: {i}/3 {text}", file=sys.stderr, flush=True))
        truth = true_values(fabric)
        for k in FIVE:
            value, sd = float(result.values[k]), float(result.stderr[k])
            rows.append({"fabric": name, "parameter": k, "true": float(truth[k]), "start": float(truth[k] * START_FACTORS[k]),
                         "fitted": value, "stderr": sd, "relative_error": value / float(truth[k]) - 1,
                         "z": (value - float(truth[k])) / sd, "identifiable": bool(result.identifiable[k])})
        rows[-1]["fit_seconds"] = time.perf_counter() - t1
        rows[-1]["simulate_seconds"] = t1 - t0
        rows[-1]["converged"] = bool(result.converged)
        print(result.summary(), file=sys.stderr, flush=True)
    worst = max(abs(r["relative_error"]) for r in rows)
    worst_z = max(abs(r["z"]) for r in rows)
    lines = ["# Five-parameter recovery (issue 16)", "",
             f"Start ×{START_FACTORS} off; seed {args.seed}. Goal: every parameter within 5 %, |z| < 2.", "",
             "| fabric | parameter | true | fitted ± stderr | error | z |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['fabric']} | {r['parameter']} | {r['true']:.4g} | {r['fitted']:.4g} ± {r['stderr']:.2g} | "
                     f"{100 * r['relative_error']:+.2f} % | {r['z']:+.2f} |")
    fits = [r for r in rows if "fit_seconds" in r]
    lines += ["", f"Largest error {100 * worst:.2f} %, largest |z| {worst_z:.2f}; fits took "
                  + ", ".join(f"{r['fabric']} {r['fit_seconds']:.0f} s" for r in fits)
                  + f"; all converged: {all(r['converged'] for r in fits)}."]
    write_text(out / "five_parameter_recovery.md", "\n".join(lines) + "\n")
    write_text(out / "five_parameter_recovery.json", json.dumps({"provenance": source_fingerprint(), "rows": rows},
                                                               indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
