"""Speed and accuracy of calibration, as JSON (one object per line).

    python benchmarks/fit.py             # strips, the exact elastica, a rotated Cusick shadow, the joint example
    python benchmarks/fit.py --no-joint  # skip the joint fit with the Cusick drape (the slow one)

Each fit starts from a wrong bending rigidity (×2.5 for single strips) on synthetic scans
(0.5 mm noise) of a known fabric. "first_s" includes compilation; "warm_s" is a second fit
of the same structure with other data (the compiled optimiser is reused).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import clothjax as cj
import fitting
from clothjax import lab
from fitting.examples import reference_strip, strip_scan


def emit(record):
    print(json.dumps(record), flush=True)


def timed_fit(make_measurements, **kwargs):
    times, result = [], None
    for seed in (0, 1):
        t0 = time.perf_counter()
        result = fitting.fit_joint(make_measurements(seed), **kwargs)
        times.append(time.perf_counter() - t0)
    return result, times


def report(name, result, times, truth: dict):
    emit({"fit": name, "first_s": times[0], "warm_s": times[-1], "n_evals": result.n_evals,
          "converged": result.converged,
          "fitted": {k: np.asarray(v).tolist() for k, v in result.values.items()},
          "stderr": {k: np.asarray(v).tolist() for k, v in result.stderr.items()},
          "z_score": {k: ((np.asarray(result.values[k]) - t) / np.asarray(result.stderr[k])).tolist()
                      for k, t in truth.items()}})


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--no-joint", action="store_true")
    args = p.parse_args()
    cotton = cj.named_fabrics()["cotton"]
    strips = {d: reference_strip(cotton, direction=d) for d in ("warp", "weft")}

    def scan(direction, seed):
        return strip_scan(strips[direction], np.random.default_rng(seed), outliers=0)

    result, times = timed_fit(lambda s: [("cantilever", scan("warp", s), {})],
                              fabric=cotton.replace(bend=cotton.bend * 2.5), free=("bend",))
    report("cantilever warp, free bend", result, times, {"bend": np.asarray(cotton.bend)})

    result, times = timed_fit(lambda s: [("cantilever", scan("warp", s), {"direction": "warp"}),
                                         ("cantilever", scan("weft", s + 10), {"direction": "weft"})],
                              fabric=cotton.replace(bend=3e-5), free=("bend_warp", "bend_weft"))
    report("cantilever warp + weft, free bend_warp, bend_weft", result, times,
           {"bend_warp": float(cotton.bend[0]), "bend_weft": float(cotton.bend[1])})

    # the exact heavy elastica (scipy solve_bvp) as noise-free points across the strip
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import heavy_elastica_centreline

    for gamma in (2.0, 8.0, 20.0):
        bend = 0.2 * cj.GRAVITY * 0.15**3 / gamma
        x, drop = heavy_elastica_centreline(gamma)
        pts = np.array([(0.15 * a, y, -0.15 * b) for a, b in zip(x, drop) for y in np.linspace(0, 0.025, 11)])
        for factor in (10.0, 0.1):
            t0 = time.perf_counter()
            r = fitting.fit("cantilever", pts, fabric=cj.Fabric(0.2, 5000, 50, factor * bend), free=("bend",))
            emit({"fit": "heavy elastica (solve_bvp)", "gamma": gamma, "start": factor,
                  "seconds_incl_compile": time.perf_counter() - t0, "converged": r.converged,
                  "bend_relative_error": float(r.values["bend"][0] / bend - 1), "n_evals": r.n_evals})
        jax.clear_caches()  # each strip geometry compiles anew; free the old executables

    # a Cusick shadow with 1 mm noise, turned by a random angle
    rng = np.random.default_rng(5)
    theta, radius = lab.shadow_profile(lab.cusick(cotton), 360)
    contour = fitting.ShadowContour(np.asarray(theta) + rng.uniform(0, 2 * np.pi),
                                    np.asarray(radius) + rng.normal(0, 1e-3, 360))
    for factor in (2.0, 0.5):
        t0 = time.perf_counter()
        r = fitting.fit("cusick", contour, fabric=cotton.replace(bend=cotton.bend * factor), free=("bend",),
                        noise=1e-3)
        err = float(r.values["bend"][0] / cotton.bend[0] - 1)
        emit({"fit": "Cusick shadow, 1 mm noise, random rotation", "start": factor,
              "seconds_incl_compile": time.perf_counter() - t0, "converged": r.converged,
              "bend_relative_error": err, "relative_stderr": float(r.stderr["bend"][0] / r.values["bend"][0]),
              "n_evals": r.n_evals})

    if not args.no_joint:
        truth = fitting.example_fabric()
        t0 = time.perf_counter()
        result = fitting.fit_joint(fitting.example_measurements(which=("cantilever_warp", "cantilever_weft", "cusick")),
                                   fabric=truth.replace(bend=3e-5),
                                   free=("bend_warp", "bend_weft"))
        report("built-in example: warp + weft strips + Cusick contour", result, [time.perf_counter() - t0],
               {"bend_warp": float(truth.bend[0]), "bend_weft": float(truth.bend[1])})


if __name__ == "__main__":
    main()
