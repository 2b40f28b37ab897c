"""Calibration at lab scale, as JSON (one object per line).

    python benchmarks/calibration.py --peirce       # Peirce strips of 7 fabrics, warp and weft (~2 min)
    python benchmarks/calibration.py --many 100     # 100 fits of strips of different lengths (~5 min)

`--peirce`: virtual Peirce cantilever strips (ASTM D1388 / BS 3356: 2.5 cm wide, overhang
2.2 bending lengths, as the test produces) of seven representative fabrics, bending lengths
0.9–4 cm, densities 0.05–0.35 kg/m². Each target is the exact heavy elastica of its strip
(`lab.heavy_elastica`, 400 segments) as a noise-free point cloud of the strip's mid-surface
(41 points along × 10 across). `fitting.fit("cantilever", scan, free=("bend",),
length=L)` with default settings from 2× the true B. Per fit: the error in B, the reported
standard error and discretisation estimate, and the wall time ("first" of a mesh topology
includes compilation; every strip here has the default topology, so only the first fit
compiles).

`--many N`: N fits in one process of strips 3–12 cm long (lengths spread evenly, fabric
fixed), each to the elastica of its own strip (made before the fits start): total time of
the fits, the time of the first fit, the median of the others, peak RSS, and the process's
memory mappings after each tenth fit.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np

import clothjax as cj
from clothjax import lab
from fitting import fit

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import peak_rss_mb  # noqa: E402

WIDTH = 0.025  # m, the standard strip
OVERHANG = 2.2  # bending lengths
ALONG, ACROSS = 41, 10  # target points
START = 2.0  # × the true B

FABRICS = {  # name: (density kg/m², c_warp m, c_weft m); representative of the published ranges
    "chiffon": (0.05, 0.010, 0.009),
    "viscose twill": (0.12, 0.016, 0.013),
    "cotton poplin": (0.12, 0.020, 0.016),
    "wool crepe": (0.20, 0.023, 0.020),
    "linen": (0.19, 0.030, 0.025),
    "denim": (0.32, 0.036, 0.030),
    "canvas": (0.35, 0.040, 0.034),
}


def emit(record):
    print(json.dumps(record), flush=True)


def maps() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return -1


def elastica_scan(length: float, gamma: float) -> np.ndarray:
    """(ALONG·ACROSS, 3) points on the mid-surface of the exact heavy elastica of a strip."""
    nodes = np.asarray(lab.heavy_elastica(gamma, n=400)) * length
    s, k = np.linspace(0, 1, nodes.shape[0]), np.linspace(0, 1, ALONG)
    x, z = np.interp(k, s, nodes[:, 0]), -np.interp(k, s, nodes[:, 1])
    return np.concatenate([np.stack([x, np.full(ALONG, v), z], 1) for v in np.linspace(0, WIDTH, ACROSS)])


def one_fit(density: float, bend: float, length: float, direction: str, target: np.ndarray | None = None) -> dict:
    fabric = cj.Fabric(density=density, stretch=(5000.0, 3000.0), shear=50.0, bend=(START * bend, START * bend))
    if target is None:
        target = elastica_scan(length, density * cj.GRAVITY * length**3 / bend)
    t0 = time.perf_counter()
    result = fit("cantilever", target, fabric=fabric, free=("bend",), length=length, direction=direction)
    seconds = time.perf_counter() - t0
    g = ("warp", "weft").index(direction)
    value = float(np.asarray(result.values["bend"])[g])
    return {"length_m": length, "direction": direction, "bend_true": bend, "bend_fit": value,
            "relative_error": value / bend - 1, "relative_stderr": float(np.asarray(result.stderr["bend"])[g]) / value,
            "relative_discretisation": float(np.asarray(result.discretisation["bend"])[g]) / value,
            "seconds": seconds, "n_evals": result.n_evals, "converged": result.converged}


def peirce() -> None:
    records = []
    for name, (density, c_warp, c_weft) in FABRICS.items():
        for direction, c in (("warp", c_warp), ("weft", c_weft)):
            record = {"fabric": name, "c_m": c, **one_fit(density, density * cj.GRAVITY * c**3, OVERHANG * c, direction)}
            records.append(record)
            emit(record)
    errors = [abs(r["relative_error"]) for r in records]
    emit({"summary": "peirce", "fits": len(records), "max_abs_relative_error": max(errors),
          "within_1_percent": sum(e <= 0.01 for e in errors), "first_s": records[0]["seconds"],
          "max_later_s": max(r["seconds"] for r in records[1:]), "peak_rss_mb": peak_rss_mb()})


def many(n: int) -> None:
    density, c = 0.2, 0.025
    bend = density * cj.GRAVITY * c**3
    lengths = np.linspace(0.03, 0.12, n)
    # the targets first: each exact elastica takes ~0.3 s, which is not the fits' time
    targets = [elastica_scan(float(length), density * cj.GRAVITY * length**3 / bend) for length in lengths]
    t_start, times, errors = time.perf_counter(), [], []
    for i, (length, target) in enumerate(zip(lengths, targets)):
        record = one_fit(density, bend, float(length), "warp", target)
        times.append(record["seconds"])
        errors.append(record["relative_error"])
        if (i + 1) % 10 == 0 or i == 0:
            emit({"fits_done": i + 1, "maps": maps(), "peak_rss_mb": peak_rss_mb(), "last_s": record["seconds"]})
    total = time.perf_counter() - t_start
    warm = statistics.median(times[1:]) if n > 1 else math.nan
    mean = statistics.mean(times[1:]) if n > 1 else math.nan
    emit({"summary": "many", "fits": n, "total_s": total, "first_s": times[0], "median_warm_s": warm,
          "mean_warm_s": mean, "bound_s": n * warm + (times[0] - warm), "peak_rss_mb": peak_rss_mb(), "maps": maps(),
          "max_abs_relative_error": max(abs(e) for e in errors)})


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--peirce", action="store_true")
    p.add_argument("--many", type=int, default=0, metavar="N")
    args = p.parse_args()
    if not (args.peirce or args.many):
        p.error("choose --peirce and/or --many N")
    if args.peirce:
        peirce()
    if args.many:
        many(args.many)


if __name__ == "__main__":
    main()
