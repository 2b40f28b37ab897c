"""Garments sewn onto the built-in mannequin: wall time, seam gaps, penetration. JSON lines.

    python benchmarks/garments.py                          # shipped garments + GarmentCode's, 1 cm
    python benchmarks/garments.py --resolution 0.02 --only skirt shirt
    python benchmarks/garments.py --only shirt --self-collision 0.002
    python benchmarks/garments.py --only skirt --coarse 0            # sewn from flat at 1 cm

Each garment is sewn by the `clothjax garment` command in a new process, so its wall time
includes starting Python, meshing, the mannequin, compiling (on an empty compiled-program
cache) and writing the files (the issue's goal: ≤ 60 s at 1 cm, compilation included). At 1
cm the command sews on a 2 cm mesh first (`garment.COARSE_SPACING`; `--coarse 0`: not). From the written .h5: the largest
seam gap (goal ≤ 3 mm), the share of particles more than 2 mm inside the body (goal
< 0.1 %), whether any position is NaN, the Newton steps, and the mesh edges that pierce
another layer of the garment (`layer_crossings`, goal 0); for a pleated garment, the fold
angles of its creases (0/10/50/90th percentiles of |θ|, degrees; pressed: 180). `--self-collision THICKNESS` sews
with the layers kept that far apart (`clothjax garment --self-collision`).

Garments: the shipped skirt, shirt, dress and pleated skirt, and GarmentCode's own flare skirt,
pencil dress, shirt, hoodie and jumpsuit (`tests/data/garmentcode/`, unmodified copies from its
repository); `gc_shirt_unplaced` is GarmentCode's shirt with every panel's `translation` and
`rotation` deleted, so the command arranges its panels round the body (`garment.arrange`).
`--wrap` rolls placed panels round the body too (`clothjax garment --wrap`); `--friction MU`
and `--seam-bending` sew with the body's friction and bending seams (`clothjax garment`'s).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "garmentcode"
GARMENTS = {"skirt": "skirt", "shirt": "shirt", "dress": "dress", "pleated_skirt": "pleated_skirt",
            "gc_flare_skirt": str(DATA / "flare_skirt_specification.json"),
            "gc_pencil_dress": str(DATA / "dress_pencil_specification.json"),
            "gc_shirt": str(DATA / "shirt_mean_specification.json"),
            "gc_hoodie": str(DATA / "hoody_mean_specification.json"),
            "gc_jumpsuit": str(DATA / "js_mean_all_specification.json"),
            "gc_shirt_unplaced": "unplaced:" + str(DATA / "shirt_mean_specification.json")}


def _unplaced(path: str, folder: str) -> str:
    """A copy of a GarmentCode file in `folder` without its panels' placements."""
    spec = json.loads(Path(path).read_text())
    for panel in spec["pattern"]["panels"].values():
        panel.pop("translation", None), panel.pop("rotation", None)
    copy = Path(folder) / Path(path).name.replace("_specification", "_unplaced_specification")
    copy.write_text(json.dumps(spec))
    return str(copy)


def sew(name: str, pattern: str, resolution: float, self_collision: float | None = None,
        coarse: float | None = None, wrap: bool = False, friction: float | None = None,
        seam_bending: bool = False, symmetric: bool = False) -> dict:
    from clothjax.garment import Mannequin

    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as source:
        if pattern.startswith("unplaced:"):
            pattern = _unplaced(pattern.removeprefix("unplaced:"), source)
        start = time.perf_counter()
        layers = [] if self_collision is None else ["--self-collision", str(self_collision)]
        layers += [] if coarse is None else ["--coarse", str(coarse)]
        layers += ["--wrap"] if wrap else []
        layers += [] if friction is None else ["--friction", str(friction)]
        layers += ["--seam-bending"] if seam_bending else []
        layers += ["--symmetric"] if symmetric else []
        # an empty compiled-program cache: the time includes every compilation
        env = {**os.environ, "CLOTHJAX_CACHE": str(Path(out) / "compiled")}
        proc = subprocess.run([sys.executable, "-m", "clothjax.cli", "garment", pattern, "--resolution",
                               str(resolution), "--out", out, *layers], capture_output=True, text=True, env=env)
        wall = time.perf_counter() - start
        record = {"garment": name, "resolution_m": resolution, "self_collision_m": self_collision,
                  "coarse_m": coarse, "wrap": wrap, "friction": friction, "seam_bending": seam_bending,
                  "symmetric": symmetric,
                  "wall_s": round(wall, 1), "exit": proc.returncode}
        if proc.returncode != 0:
            record["error"] = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
            return record
        (h5,) = Path(out).glob("*.h5")
        with h5py.File(h5) as f:
            x, seams = f["positions"][...], f["seams"][...]
            solver = {k.split("/", 1)[1]: f.attrs[k] for k in f.attrs if k.startswith("solver/")}
        folds = _fold_angles(pattern, resolution, x, symmetric)  # while the pattern's copy exists
    depth = -np.asarray(Mannequin.make().signed_distance(jnp.asarray(x)))
    gaps = np.linalg.norm(x[seams[:, 0]] - x[seams[:, 1]], axis=1)
    record.update(particles=len(x), newton_steps=int(solver["newton_steps"]),
                  coarse_newton_steps=int(solver["coarse_newton_steps"]), solve_s=round(float(solver["seconds"]), 1),
                  largest_seam_gap_mm=round(1e3 * float(gaps.max()), 2),
                  inside_2mm_percent=round(100 * float(np.mean(depth > 2e-3)), 3),
                  deepest_mm=round(1e3 * float(depth.max()), 2), layer_crossings=int(solver["layer_crossings"]),
                  nan=bool(np.isnan(x).any()))
    record.update(folds)
    return record


def _fold_angles(pattern: str, resolution: float, x: np.ndarray, symmetric: bool = False) -> dict:
    """Percentiles of the creases' |fold angle| (degrees) at positions x, if the pattern has folds."""
    from clothjax import garment

    p = garment.shipped(pattern) if pattern in garment.SHIPPED else garment.read_garmentcode(pattern)
    mesh = garment.mesh_pattern(p, resolution, symmetric=symmetric)  # the command's own mesh: deterministic
    if mesh.creases is None or mesh.n_particles != len(x):
        return {}
    # the pleats' pressed folds; the seams' hinges rest flat
    pressed = np.asarray(mesh.creases.rest_angle) != 0.0
    if not pressed.any():
        return {}
    angles = np.abs(np.degrees(np.asarray(mesh.creases.angles(jnp.asarray(x)))))[pressed]
    return {"fold_angle_percentiles_deg": dict(zip(("0", "10", "50", "90"),
                                                   np.percentile(angles, [0, 10, 50, 90]).round(1).tolist()))}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", type=float, default=0.01)
    p.add_argument("--only", nargs="*", choices=list(GARMENTS))
    p.add_argument("--self-collision", type=float, metavar="THICKNESS", help="keep the layers this far apart, m")
    p.add_argument("--coarse", type=float, metavar="SPACING",
                   help="`clothjax garment --coarse` (default: the command's; 0 sews the fine mesh from flat)")
    p.add_argument("--wrap", action="store_true", help="`clothjax garment --wrap`: placed panels rolled round the body")
    p.add_argument("--friction", type=float, metavar="MU", help="`clothjax garment --friction`: the body's friction")
    p.add_argument("--seam-bending", action="store_true", help="`clothjax garment --seam-bending`")
    p.add_argument("--symmetric", action="store_true", help="`clothjax garment --symmetric`")
    args = p.parse_args()
    for name in args.only or GARMENTS:
        print(json.dumps(sew(name, GARMENTS[name], args.resolution, args.self_collision, args.coarse, args.wrap,
                             args.friction, args.seam_bending, args.symmetric)), flush=True)


if __name__ == "__main__":
    main()
