"""Parameter recovery: can a warp + weft cantilever scan give back the bending rigidities?

For K realistic fabrics (default 8; sampled with a fixed seed: bending length c_warp 1-3.3 cm
log-uniform, density 0.07-0.32 kg/m², warp/weft bending ratio B_w/B_f 0.5-2 log-uniform,
stretch 5000/3000 N/m, shear 50 N/m) this script

1. simulates the warp and the weft cantilever strip (15 cm; a strip whose
   Γ = ρ g L³ / B falls outside [1, 60] is cut to Peirce's standard overhang L = 2c,
   Γ ≈ 8, rounded to 5 mm, and the length used is recorded),
2. makes a synthetic 3D scan of each strip: 400 points sampled uniformly on the draped
   surface (overhang x > 0 only), plus N(0, σ) noise per coordinate (σ = 0.5 mm),
3. fits B_warp and B_weft jointly to both scans (`fitting.fit_joint`, density,
   stretch and shear known) from a start fabric with both rigidities 2× or 0.5× the truth
   (alternating), and
4. compares: relative error, and z = (fit − true) / stderr, which should be ~N(0, 1) if the
   reported standard errors are honest.

Outputs (written atomically) in --out: recover.md (table + summary), recover.png (fitted
vs true B, and relative error ± stderr), recover.json (raw records). `--quick` (3 fabrics)
is a smoke test and writes recover_quick.* instead, so it never overwrites a full run.

    /tmp/venv/bin/python experiments/recover.py            # 8 fabrics, ~9 min on 2 cores
    /tmp/venv/bin/python experiments/recover.py --n 12     # the first 8 are the same fabrics; ~13 min
    /tmp/venv/bin/python experiments/recover.py --quick    # 3 fabrics, ~4 min

Each distinct pair of strip lengths is a new problem structure for the fit, so nearly
every fabric pays one compilation (~60 s); the fits themselves take a few seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np
import trimesh

import clothjax as cj
from clothjax import lab
from clothjax.drape import atomic_path
from fitting import fit_joint
from fitting.examples import reference_strip
from provenance import source_fingerprint, write_text  # experiments/provenance.py

GRAINS = ("warp", "weft")
N_DEFAULT = 8  # fabrics; 12 take ~13 min on 2 shared cores (one ~45-60 s compilation each)
DEFAULT_LENGTH = 0.15  # m, strip overhang when Γ is reasonable
WIDTH = 0.025  # m, strip width (BS 3356 / ASTM D1388)
GAMMA_OK = (1.0, 60.0)  # strips with Γ = ρ g L³ / B outside this range are re-cut
LENGTH_STEP = 0.005  # m, re-cut lengths are rounded to this
MIN_LENGTH = 0.010  # m, at least two 5 mm elements along the strip
STRETCH = (5000.0, 3000.0)  # N/m
SHEAR = 50.0  # N/m
C_WARP = (0.010, 0.033)  # m, warp bending length range (log-uniform)
DENSITY = (0.07, 0.32)  # kg/m² (uniform)
RATIO = (0.5, 2.0)  # B_warp / B_weft (log-uniform)
POINTS = 400  # scan points per strip
OVERSAMPLE = 4  # surface samples drawn per kept point (the clamp part is discarded)
START_FACTORS = (2.0, 0.5)  # start bend = factor × truth, alternating over fabrics


# ------------------------------------------------------------------------------ the fabrics
def sample_fabrics(n: int, seed: int) -> list[dict]:
    """n fabric specifications (c_warp m, density kg/m², ratio B_w/B_f, B_w, B_f N·m)."""
    rng = np.random.default_rng(seed)
    specs = []
    for _ in range(n):
        c_warp = math.exp(rng.uniform(math.log(C_WARP[0]), math.log(C_WARP[1])))
        density = rng.uniform(*DENSITY)
        ratio = math.exp(rng.uniform(math.log(RATIO[0]), math.log(RATIO[1])))
        b_warp = density * cj.GRAVITY * c_warp**3
        specs.append({"c_warp_m": c_warp, "density": density, "ratio": ratio,
                      "bend_warp": b_warp, "bend_weft": b_warp / ratio})
    return specs


def make_fabric(spec: dict, factor: float = 1.0) -> cj.Fabric:
    return cj.Fabric(density=spec["density"], stretch=STRETCH, shear=SHEAR,
                     bend=(factor * spec["bend_warp"], factor * spec["bend_weft"]))


def gamma(density: float, bend: float, length: float) -> float:
    """Γ = ρ g L³ / B, the weight-to-stiffness number of a strip."""
    return density * cj.GRAVITY * length**3 / bend


def strip_length(density: float, bend: float) -> float:
    """The overhang to test: 15 cm if its Γ is in GAMMA_OK, else Peirce's L = 2c (Γ ≈ 8)
    rounded to LENGTH_STEP."""
    if GAMMA_OK[0] <= gamma(density, bend, DEFAULT_LENGTH) <= GAMMA_OK[1]:
        return DEFAULT_LENGTH
    c = (bend / (density * cj.GRAVITY)) ** (1.0 / 3.0)
    return max(MIN_LENGTH, round(2 * c / LENGTH_STEP) * LENGTH_STEP)


# ------------------------------------------------------------------------------ the scans
def synthetic_scan(drape, noise: float, seed: int) -> np.ndarray:
    """POINTS points uniform on the drape's overhang (x > 0), plus N(0, noise) per coordinate, m."""
    points, _ = trimesh.sample.sample_surface(drape.to_trimesh(), OVERSAMPLE * POINTS, seed=seed)
    points = points[points[:, 0] > 0]
    if len(points) < POINTS:
        raise RuntimeError(f"only {len(points)} surface samples on the overhang; raise OVERSAMPLE")
    rng = np.random.default_rng([seed, 1])  # independent of the sampling stream
    return points[:POINTS] + rng.normal(0.0, noise, (POINTS, 3))


def simulate_strips(spec: dict, noise: float, seed: int) -> dict:
    """Per grain: length used, its Γ, the true drape's chord angle, and the noisy scan."""
    fabric = make_fabric(spec)
    strips = {}
    for g, grain in enumerate(GRAINS):
        bend = spec[f"bend_{grain}"]
        length = strip_length(spec["density"], bend)
        drape = reference_strip(fabric, length=length, width=WIDTH, direction=grain)
        if not bool(drape.converged):
            raise RuntimeError(f"the true {grain} strip did not settle")
        strips[grain] = {"length": length, "gamma": gamma(spec["density"], bend, length),
                         "chord_deg": float(lab.chord_angle(drape)),
                         "points": synthetic_scan(drape, noise, seed=seed + g)}
    return strips


# ------------------------------------------------------------------------------ one fabric
def fit_with_retry(measurements: list, start: cj.Fabric, noise: float):
    """fit_joint B_warp, B_weft; if that does not converge, fit again from the best point it
    evaluated (a failed BFGS line search can leave fit_joint at a point worse than its best
    evaluation; see experiments/README.md). Returns the result and, if retried, a summary
    of the first attempt (else None)."""
    free = ("bend_warp", "bend_weft")
    result = fit_joint(measurements, fabric=start, free=free, noise=noise)
    if result.converged:
        return result, None
    good = [h for h in result.history if np.isfinite(h["loss"]) and h["loss"] < 1e12]
    first = {"fit_warp": float(result.values["bend_warp"]), "fit_weft": float(result.values["bend_weft"]),
             "loss": float(result.loss), "message": result.message, "n_evals": int(result.n_evals),
             "seconds": float(result.seconds),
             "best_evaluated_loss": min((h["loss"] for h in good), default=float("nan"))}
    if not good:
        return result, first
    best = min(good, key=lambda h: h["loss"])
    restart = start.replace(bend=(best["bend_warp_N_m"], best["bend_weft_N_m"]))
    return fit_joint(measurements, fabric=restart, free=free, noise=noise), first


def recover_one(index: int, spec: dict, noise: float, seed: int) -> dict:
    """Simulate, scan and fit one fabric; returns a flat record."""
    t0 = time.perf_counter()
    strips = simulate_strips(spec, noise, seed=1000 * seed + 10 * index)
    factor = START_FACTORS[index % len(START_FACTORS)]
    measurements = [("cantilever", strips[g]["points"], {"direction": g, "length": strips[g]["length"],
                                                         "width": WIDTH}) for g in GRAINS]
    result, first = fit_with_retry(measurements, make_fabric(spec, factor), noise)
    record = {"index": index, **{k: float(v) for k, v in spec.items()}, "start_factor": factor,
              "converged": bool(result.converged), "message": result.message, "loss": float(result.loss),
              "n_evals": int(result.n_evals) + (first["n_evals"] if first else 0),
              "fit_seconds": float(result.seconds) + (first["seconds"] if first else 0.0),
              "retried": first is not None, "first_attempt": first, "seconds": time.perf_counter() - t0}
    for g, grain in enumerate(GRAINS):
        true, fitted = spec[f"bend_{grain}"], float(result.values[f"bend_{grain}"])
        stderr = float(result.stderr[f"bend_{grain}"])
        record.update({
            f"length_{grain}": strips[grain]["length"], f"gamma_{grain}": strips[grain]["gamma"],
            f"chord_{grain}_deg": strips[grain]["chord_deg"], f"fit_{grain}": fitted, f"stderr_{grain}": stderr,
            f"relerr_{grain}": fitted / true - 1.0,
            f"z_{grain}": (fitted - true) / stderr if stderr > 0 else float("nan"),
            f"rms_{grain}_m": float(result.rms[g]),
        })
    return record


def failed_record(index: int, spec: dict, error: Exception) -> dict:
    nan = float("nan")
    return {"index": index, **{k: float(v) for k, v in spec.items()}, "converged": False, "retried": False,
            "message": f"error: {type(error).__name__}: {error}",
            **{f"{k}_{g}": nan for k in ("fit", "stderr", "relerr", "z", "length", "gamma") for g in GRAINS}}


def progress_line(r: dict, n: int) -> str:
    head = (f"[{r['index'] + 1}/{n}] c_w={100 * r['c_warp_m']:.2f} cm rho={r['density']:.3f} "
            f"Bw/Bf={r['ratio']:.2f}")
    if r["message"].startswith("error"):
        return f"{head}  {r['message']}"
    grains = "  ".join(f"{g}: L={100 * r[f'length_{g}']:.1f} cm G={r[f'gamma_{g}']:.1f} "
                       f"err={100 * r[f'relerr_{g}']:+.3f}% z={r[f'z_{g}']:+.2f}" for g in GRAINS)
    status = ("ok" if r["converged"] else "NOT CONVERGED") + (" (retried)" if r["retried"] else "")
    return f"{head}  {grains}  {status} {r['seconds']:.1f} s"


# ------------------------------------------------------------------------------ summary
def summarise(records: list[dict], total_seconds: float, noise: float, seed: int) -> list[str]:
    ok = [r for r in records if not r["message"].startswith("error")]
    lines = [f"- fabrics: {len(records)} (seed {seed}), fits converged: "
             f"{sum(r['converged'] for r in records)}/{len(records)} "
             f"({sum(bool(r.get('retried')) for r in records)} after a retry), noise σ = {1e3 * noise:.2f} mm, "
             f"{POINTS} points per strip"]
    for grain in GRAINS:
        err = np.abs([r[f"relerr_{grain}"] for r in ok])
        if err.size:
            lines.append(f"- |relative error| B_{grain}: median {100 * np.median(err):.3f} %, "
                         f"max {100 * np.max(err):.3f} %")
    z = np.array([r[f"z_{g}"] for r in ok for g in GRAINS])
    z = z[np.isfinite(z)]
    if z.size:
        lines.append(f"- z = (fit − true)/stderr over {z.size} estimates: |z| < 2 for "
                     f"{np.mean(np.abs(z) < 2):.0%}, mean {np.mean(z):+.2f}, std {np.std(z, ddof=1) if z.size > 1 else float('nan'):.2f}")
    rel_se = np.array([r[f"stderr_{g}"] / r[f"fit_{g}"] for r in ok for g in GRAINS])
    if rel_se.size:
        lines.append(f"- reported relative stderr: median {100 * np.median(rel_se):.3f} % "
                     f"(range {100 * rel_se.min():.3f}–{100 * rel_se.max():.3f} %)")
    lengths = sorted({round(100 * r[f"length_{g}"], 1) for r in ok for g in GRAINS})
    lines.append(f"- strip lengths used: {', '.join(f'{x:g}' for x in lengths)} cm")
    lines.append(f"- total time {total_seconds:.0f} s ({total_seconds / max(len(records), 1):.0f} s per fabric, "
                 f"fits alone {sum(r.get('fit_seconds', 0.0) for r in records):.0f} s)")
    return lines


def markdown(records: list[dict], summary: list[str]) -> str:
    head = ("| # | c_w cm | ρ kg/m² | B_w/B_f | start | L_w, L_f cm | Γ_w, Γ_f | B_w true | B_w fit ± se | err_w % "
            "| z_w | B_f true | B_f fit ± se | err_f % | z_f | conv | evals | s |")
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        if r["message"].startswith("error"):
            rows.append(f"| {r['index'] + 1} | {100 * r['c_warp_m']:.2f} | {r['density']:.3f} | {r['ratio']:.2f} | "
                        f"{r['message']} |")
            continue
        cells = [f"{r['index'] + 1}", f"{100 * r['c_warp_m']:.2f}", f"{r['density']:.3f}", f"{r['ratio']:.2f}",
                 f"{r['start_factor']:g}×", f"{100 * r['length_warp']:.1f}, {100 * r['length_weft']:.1f}",
                 f"{r['gamma_warp']:.1f}, {r['gamma_weft']:.1f}"]
        for g in GRAINS:
            cells += [f"{r[f'bend_{g}']:.3e}", f"{r[f'fit_{g}']:.3e} ± {r[f'stderr_{g}']:.1e}",
                      f"{100 * r[f'relerr_{g}']:+.3f}", f"{r[f'z_{g}']:+.2f}"]
        conv = ("yes" if r["converged"] else "**no**") + (" (retried)" if r["retried"] else "")
        cells += [conv, f"{r['n_evals']}", f"{r['seconds']:.0f}"]
        rows.append("| " + " | ".join(cells) + " |")
    return ("# Parameter recovery: B_warp, B_weft from warp + weft cantilever scans\n\n"
            "Synthetic scans of simulated strips, fitted jointly (`fitting.fit_joint`, "
            "free = bend_warp, bend_weft). B in N·m; err = fit/true − 1; z = (fit − true)/stderr; "
            "s = simulate + scan + fit (includes compilation); \"retried\": the first fit did not "
            "converge and was re-run from its best evaluated point.\n\n"
            + "\n".join(rows) + "\n\n## Summary\n\n" + "\n".join(summary) + "\n")


# ------------------------------------------------------------------------------ output
def plot(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    ok = [r for r in records if not r["message"].startswith("error")]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    for grain, colour in zip(GRAINS, ("tab:blue", "tab:orange")):
        true = np.array([r[f"bend_{grain}"] for r in ok])
        fitted = np.array([r[f"fit_{grain}"] for r in ok])
        se = np.array([r[f"stderr_{grain}"] for r in ok])
        ax.errorbar(true, fitted, yerr=se, fmt="o", ms=5, color=colour, capsize=3, label=f"B_{grain}")
        bx.errorbar(true, 100 * (fitted / true - 1), yerr=100 * se / true, fmt="o", ms=5, color=colour,
                    capsize=3, label=f"B_{grain}")
    if ok:
        lo = min(min(r["bend_warp"], r["bend_weft"]) for r in ok) / 1.5
        hi = max(max(r["bend_warp"], r["bend_weft"]) for r in ok) * 1.5
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="y = x")
        bx.axhline(0.0, color="k", lw=1, ls="--")
    ax.set(xscale="log", yscale="log", xlabel="true B (N·m)", ylabel="fitted B (N·m)",
           title="fitted vs true bending rigidity (±1 stderr)")
    bx.set(xscale="log", xlabel="true B (N·m)", ylabel="fit / true − 1 (%)", title="relative error ± 1 stderr")
    bx.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    for a in (ax, bx):
        a.legend()
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def write_outputs(records: list[dict], summary: list[str], out: Path, stem: str, meta: dict) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.md", out / f"{stem}.json", out / f"{stem}.png"]
    write_text(paths[0], markdown(records, summary))
    payload = {"meta": meta, "summary": summary, "records": records}
    write_text(paths[1], json.dumps(payload, indent=1, allow_nan=True))
    plot(records, paths[2])
    return paths


# ------------------------------------------------------------------------------ CLI
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=N_DEFAULT, help=f"number of fabrics (default {N_DEFAULT})")
    p.add_argument("--seed", type=int, default=0, help="seed of the fabric sample and scans (default 0)")
    p.add_argument("--noise", type=float, default=5e-4, help="scan noise σ per coordinate, m (default 5e-4)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out", help="output folder")
    p.add_argument("--quick", action="store_true", help="smoke test: 3 fabrics, outputs recover_quick.*")
    args = p.parse_args(argv)
    if args.quick:
        args.n = 3
    if args.n < 1 or not args.noise > 0:
        p.error("--n must be >= 1 and --noise > 0")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    specs = sample_fabrics(args.n, args.seed)
    records = []
    for i, spec in enumerate(specs):
        try:
            record = recover_one(i, spec, args.noise, args.seed)
        except Exception as e:  # one bad fabric should not lose the others
            record = failed_record(i, spec, e)
        records.append(record)
        print(progress_line(record, args.n), flush=True)
        # Each fit structure compiles to ~9,000 memory mappings that stay alive with the jit
        # caches; ~7 of them exceed Linux's vm.max_map_count (65,530) and LLVM aborts
        # ("Cannot allocate memory"). Fabrics rarely share a structure, so drop them.
        jax.clear_caches()
    total = time.perf_counter() - t0
    summary = summarise(records, total, args.noise, args.seed)
    source = source_fingerprint()
    summary.append(f"- code: git {source['git_head']} + working tree (clothjax, fitting sources sha256 "
                   f"{source['sources_sha256']}), run {source['utc']}")
    meta = {"n": args.n, "seed": args.seed, "noise_m": args.noise, "points_per_strip": POINTS,
            "width_m": WIDTH, "stretch_N_per_m": STRETCH, "shear_N_per_m": SHEAR, "total_seconds": total,
            **source}
    paths = write_outputs(records, summary, args.out, "recover_quick" if args.quick else "recover", meta)
    print("\n".join(summary))
    print("wrote", ", ".join(str(p) for p in paths))
    return 0 if all(r["converged"] for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
