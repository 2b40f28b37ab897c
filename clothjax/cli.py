"""The `clothjax` command: drape lab tests from the shell. Thin: parses, calls the library,
reports. Bad input gives one line on stderr and exit status 2; a failed simulation exit 1;
no partial output files either way.

Other packages add subcommands through the entry-point group "clothjax.commands": each entry
is a function register(subparsers) that adds its parsers, each with a `handler(args) -> int`
default (the `fitting` package registers `fit` and `demo` this way, so that clothjax never
imports it). The helpers without a leading underscore (argument parsers, `fabric_from_args`,
`describe`, `UsageError`) are for such subcommands."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .errors import error_message  # noqa: F401  (for subcommands)

DEFAULT_FABRIC = "cotton"


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


class UsageError(Exception):
    """Bad command-line input (exit status 2)."""


def floats(text: str) -> float | tuple[float, float]:
    """A number or a warp,weft pair."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or warp,weft pair, got {text!r}") from None
    if len(values) == 1:
        return values[0]
    if len(values) == 2:
        return values[0], values[1]
    raise argparse.ArgumentTypeError(f"expected a number or warp,weft pair, got {text!r}")


MANNEQUIN_MEASUREMENTS = ("height", "bust", "waist", "hips", "thigh", "arm_pose_angle")


def measurements(text: str) -> dict[str, float]:
    """`name=value,...` of the mannequin's measurements."""
    out = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in MANNEQUIN_MEASUREMENTS:
            raise argparse.ArgumentTypeError(
                f"expected NAME=VALUE with NAME one of {', '.join(MANNEQUIN_MEASUREMENTS)}, got {item!r}")
        try:
            out[name] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number for {name}, got {value!r}") from None
    return out


def number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def add_fabric_arguments(p: argparse.ArgumentParser) -> None:
    """The fabric: a named one, with any SI parameter overridden (start values for `fit`)."""
    p.add_argument("--fabric", default=DEFAULT_FABRIC,
                   help=f"named fabric to start from (default {DEFAULT_FABRIC}; see `clothjax fabrics`)")
    p.add_argument("--density", type=number, help="areal density, kg/m²")
    p.add_argument("--stretch", type=floats, help="tensile stiffness, N/m (or warp,weft)")
    p.add_argument("--shear", type=number, help="shear stiffness, N/m")
    p.add_argument("--bend", type=floats, help="bending rigidity, N·m (or warp,weft)")


SCENES = ("cantilever", "cusick", "tensile", "bias")
"""The lab scenes the command line knows."""

SPECIMENS = {"cantilever": (0.15, 0.025), "tensile": (0.20, 0.05), "bias": (0.30, 0.10)}
"""Default (length, width) of the strip-like specimens, m."""

EXTENSIONS = {"tensile": 0.002, "bias": 0.03}
"""Default clamp displacement of the pull tests, m."""


def add_geometry_arguments(p: argparse.ArgumentParser) -> None:
    """The lab scenes' dimensions."""
    p.add_argument("--direction", choices=["warp", "weft", "bias"], default="warp",
                   help="cantilever and tensile: grain along the strip")
    p.add_argument("--length", type=number, help="cantilever overhang (0.15), tensile gauge length (0.20) or "
                                                  "bias-extension specimen length (0.30), m")
    p.add_argument("--width", type=number, help="strip or specimen width (0.025, 0.05, 0.10), m")
    p.add_argument("--specimen-diameter", type=number, default=0.30, help="Cusick specimen, m")
    p.add_argument("--support-diameter", type=number, default=0.18, help="Cusick support disc, m")


def scene_arguments(args, scene: str) -> dict:
    """The keyword arguments of lab scene `scene` from the geometry arguments (defaults
    filled in per scene; no extension: the pull tests take theirs separately)."""
    if scene == "cusick":
        return {"specimen_diameter": args.specimen_diameter, "support_diameter": args.support_diameter}
    length, width = SPECIMENS[scene]
    out = {"length": length if args.length is None else args.length,
           "width": width if args.width is None else args.width}
    if scene != "bias":
        out["direction"] = args.direction
    return out


COMMANDS = "clothjax.commands"
"""Entry-point group of the subcommands other packages register."""


def _parser() -> argparse.ArgumentParser:
    from importlib.metadata import entry_points

    p = Parser(prog="clothjax", description="Differentiable cloth drape tests (SI units).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    drape = sub.add_parser("drape", help="drape a fabric in a lab test and write the result")
    drape.add_argument("scene", choices=SCENES)
    drape.add_argument("--out", required=True, help="output file: .h5, .obj, .ply, .stl or .png")
    add_fabric_arguments(drape)
    drape.add_argument("--damping", type=number, help="damping rate, 1/s (dynamics only)")
    drape.add_argument("--resolution", type=number, help="particle spacing, m")
    drape.add_argument("--mesh", choices=["structured", "delaunay"], default="structured",
                       help="the lab's structured mesh (grid strip, polar disc) or an irregular Delaunay one")
    add_geometry_arguments(drape)
    drape.add_argument("--extension", type=number,
                       help="tensile and bias: the moving clamp's displacement, m (default 2 mm; bias 30 mm)")
    drape.add_argument("--seed", type=int, default=0, help="Cusick: symmetry-breaking seed")
    drape.set_defaults(handler=_cmd_drape)

    sub.add_parser("fabrics", help="list the built-in fabrics").set_defaults(handler=_cmd_fabrics)

    garment = sub.add_parser("garment", help="sew a garment from its sewing pattern onto a body and drape it")
    garment.add_argument("pattern", help="a shipped garment (skirt, shirt, dress) or a GarmentCode "
                                         "specification (.json)")
    garment.add_argument("--out", required=True, help="output folder: <name>.h5, <name>.obj and <name>.png are written there")
    add_sewing_arguments(garment)
    add_fabric_arguments(garment)
    garment.set_defaults(handler=_cmd_garment)

    sweep = sub.add_parser("sweep", help="drape a grid of fabrics or specimens on all cores into one resumable file")
    sweep.add_argument("path", help="the sweep's spec (.toml); with --export, a results file (.h5)")
    sweep.add_argument("--out", help="results file (.h5; rerunning resumes it); with --export, the CSV "
                                     "(default: the results file's name with .csv)")
    add_engine_arguments(sweep)
    sweep.add_argument("--retry-failed", action="store_true", help="also rerun the tasks recorded as failed")
    sweep.add_argument("--export", choices=["csv"], help="write a results file's tasks as CSV instead of running")
    sweep.set_defaults(handler=_cmd_sweep)
    for entry in sorted(entry_points(group=COMMANDS), key=lambda e: e.name):
        entry.load()(sub)
    return p


def add_sewing_arguments(p: argparse.ArgumentParser) -> None:
    """The body and sewing options of `clothjax garment` (and of `clothjax fit garment`)."""
    p.add_argument("--body", help="body mesh (any format trimesh reads; default: the built-in mannequin)")
    p.add_argument("--body-units", choices=["m", "cm", "mm"], default="m", help="the body file's length unit")
    p.add_argument("--body-up", choices=["y", "z"], default="y",
                   help="the body file's up axis (default y, as GarmentCode's bodies)")
    p.add_argument("--mannequin", type=measurements, default={}, metavar="NAME=VALUE,...",
                   help="the built-in mannequin's measurements: height, bust, waist, hips, thigh (m) "
                        "and arm_pose_angle (degrees below the horizontal), e.g. "
                        "height=1.65,hips=1.02,arm_pose_angle=50")
    p.add_argument("--resolution", type=number, default=None, help="particle spacing, m (default 0.01)")
    p.add_argument("--max-steps", type=int, default=3000, help="Newton steps at most in each settle (default 3000)")
    p.add_argument("--seam-tolerance", type=float, default=None,
                   help="widest seam gap to leave, m: wider ones are tightened (default 0.001)")
    p.add_argument("--coarse", type=number, default=None, metavar="SPACING",
                   help="sew on a mesh this coarse first, m (default 0.02, used at --resolution 0.01 "
                        "or finer); 0 sews the fine mesh from flat")
    p.add_argument("--wrap", action="store_true",
                   help="roll every placed panel onto a cylinder around its body part before sewing "
                        "(panels without a placement always are)")
    p.add_argument("--self-collision", type=number, default=None, metavar="THICKNESS",
                   help="keep the garment's layers this far apart, m (e.g. 0.002); default: no self-collision")
    p.add_argument("--friction", type=number, default=None, metavar="MU",
                   help="the body's friction coefficient on the garment, e.g. 0.3 (default: frictionless)")
    p.add_argument("--seam-bending", action="store_true",
                   help="seams bend like the cloth across them (default: free hinges); use with --friction")
    p.add_argument("--symmetric", action="store_true",
                   help="mesh symmetric panels symmetrically and congruent ones (sleeves) alike")


def sewing_defaults() -> dict:
    """The options `add_sewing_arguments` adds, by destination, with their defaults."""
    p = argparse.ArgumentParser(add_help=False)
    add_sewing_arguments(p)
    return {a.dest: a.default for a in p._actions}


def sewing_request(args, pattern_name: str):
    """The (arranged pattern, `garment.sew` keyword arguments, the body among them) that
    parsed sewing options ask for (`add_sewing_arguments`), checked (`UsageError`) before
    any work."""
    from . import garment

    resolution = 0.01 if args.resolution is None else args.resolution
    lo, hi = GARMENT_RESOLUTION
    if not lo <= resolution <= hi:
        raise UsageError(f"--resolution must be {lo}–{hi} m, got {resolution}")
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be at least 1, got {args.max_steps}")
    tolerance = garment.SEAM_TOLERANCE if args.seam_tolerance is None else args.seam_tolerance
    if not 0 < tolerance < resolution:
        raise UsageError(f"--seam-tolerance must be a positive length below the resolution, m, got {tolerance}")
    if args.self_collision is not None and not 0 < args.self_collision < resolution:
        raise UsageError(f"--self-collision must be a positive thickness below the resolution, m, got "
                         f"{args.self_collision}")
    friction = 0.0 if args.friction is None else args.friction
    if not 0 <= friction <= 2:
        raise UsageError(f"--friction must be a coefficient from 0 (frictionless) to 2, got {args.friction}")
    coarse = garment.COARSE_SPACING if args.coarse is None else args.coarse
    if not (coarse == 0 or lo <= coarse <= hi):
        raise UsageError(f"--coarse must be 0 (none) or {lo}–{hi} m, got {args.coarse}")
    if pattern_name in garment.SHIPPED:
        pattern = garment.shipped(pattern_name)
    elif Path(pattern_name).suffix.lower() == ".json":
        pattern = garment.read_garmentcode(pattern_name)
    else:
        raise UsageError(f"pattern must be one of {', '.join(garment.SHIPPED)} or a GarmentCode .json file, "
                         f"got {pattern_name!r}")
    if args.body is not None and args.mannequin:
        raise UsageError("--mannequin sets the built-in body's measurements; it cannot go with --body")
    body = (garment.Mannequin.make(**args.mannequin) if args.body is None
            else garment.load_body(args.body, units=args.body_units, up=args.body_up))
    # before the first progress line: a panel that cannot be arranged is one line of error
    pattern = garment.arrange(pattern, body, wrap=args.wrap)
    options = dict(body=body, resolution=resolution, max_steps=args.max_steps, seam_tolerance=tolerance,
                   self_collision=args.self_collision, coarse=coarse or None, wrap=args.wrap,
                   friction=friction or None, seam_bending=args.seam_bending, symmetric=args.symmetric)
    return pattern, options


def sew_from_args(args, pattern, fabric, options: dict):
    """Sew `pattern` in `fabric` with `sewing_request`'s options, progress on stderr."""
    from . import garment

    print(f"clothjax: sewing {pattern.name} ({len(pattern.panels)} panels, {len(pattern.stitches)} stitches) "
          f"at {100 * options['resolution']:g} cm onto {'the mannequin' if args.body is None else args.body} in "
          f"{describe(fabric)}", file=sys.stderr)
    with Progress(pattern.name) as progress:
        sewn = garment.sew(pattern, fabric, progress=progress, **options)
        progress.done(sewn)
    return sewn


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """Where many independent tasks run (sweeps, batch fits)."""
    p.add_argument("--engine", choices=["local", "dask"], default="local",
                   help="local: worker processes on this machine (default); dask: a dask.distributed cluster")
    p.add_argument("--workers", type=int, help="worker processes (default: one per core; local 0: this process)")
    p.add_argument("--scheduler", help="dask: the scheduler's address (default: start a local cluster on loopback)")


def engine_from_args(args):
    from .sweep import engine

    if args.workers is not None and args.workers < (1 if args.engine == "dask" else 0):
        raise UsageError(f"--workers must be {'at least 1' if args.engine == 'dask' else '0 or more'}, got {args.workers}")
    if args.scheduler and args.engine != "dask":
        raise UsageError("--scheduler needs --engine dask")
    return engine(args.engine, workers=args.workers, scheduler=args.scheduler)


def results_path(text: str | None, command: str) -> Path:
    """The --out of a run of many tasks (sweep, batch fit): an .h5 file in a folder that exists."""
    if not text:
        raise UsageError(f"{command} needs --out RESULTS.h5")
    out = Path(text)
    if out.suffix.lower() != ".h5":
        raise UsageError(f"--out must be an .h5 file, got {out}")
    if not out.parent.is_dir():
        raise UsageError(f"output folder {out.parent} does not exist")
    return out


def _cmd_sweep(args):
    from . import sweep

    if args.export:
        path = Path(args.path)
        if not path.is_file():
            raise UsageError(f"results file {path} not found")
        if args.out and not Path(args.out).parent.is_dir():
            raise UsageError(f"output folder {Path(args.out).parent} does not exist")
        written = sweep.export_csv(path, args.out)
        print(f"wrote {written}")
        return 0
    out = results_path(args.out, "sweep")
    engine = engine_from_args(args)
    spec = sweep.load(args.path)
    resuming = out.exists()
    print(f"clothjax: sweep of {len(spec)} {spec.scene} tasks over {', '.join(spec.names) or 'nothing'} "
          f"({engine.describe()}){'; resuming ' + str(out) if resuming else ''}", file=sys.stderr)
    summary = sweep.run_sweep(spec, out, engine, retry_failed=args.retry_failed)
    failed = f", {summary['failed']} failed (see {out}:/error)" if summary["failed"] else ""
    print(f"sweep: {summary['done']} of {summary['tasks']} tasks done{failed}; ran {summary['ran']} in "
          f"{summary['seconds']:.1f} s; wrote {out}")
    return 0


class Progress:
    """Newton-step progress on stderr, at most a few lines per second, on one line that each
    report overwrites. Used as a context manager, it ends that line if the solve fails, so
    that the error is printed below it."""

    def __init__(self, label: str):
        self.label, self.last, self.start, self.open = label, 0.0, time.perf_counter(), False

    def __call__(self, step, residual, energy, damping):
        now = time.perf_counter()
        if now - self.last > 0.5:
            self.last, self.open = now, True
            print(f"\r  {self.label}: Newton step {int(step):4d}, largest force {float(residual):.2e} N",
                  end="", file=sys.stderr, flush=True)

    def done(self, drape):
        self.open = False
        print(f"\r  {self.label}: {int(drape.steps)} Newton steps in {time.perf_counter() - self.start:.1f} s"
              + " " * 20, file=sys.stderr, flush=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exception) -> None:
        if self.open:
            self.open = False
            print(file=sys.stderr, flush=True)


def fabric_from_args(args):
    from . import named_fabrics

    fabrics = named_fabrics()
    if args.fabric not in fabrics:
        raise UsageError(f"unknown fabric {args.fabric!r}: choose from {', '.join(fabrics)}")
    changes = {k: getattr(args, k, None) for k in ("density", "stretch", "shear", "bend", "damping")}
    changes = {k: v for k, v in changes.items() if v is not None}
    return fabrics[args.fabric].replace(**changes)


def _check_output(path: Path):
    from .drape import FORMATS

    if path.suffix.lower() not in FORMATS:
        raise UsageError(f"unknown output format {path.suffix!r} for {path}: use one of {', '.join(FORMATS)}")
    if not path.parent.is_dir():
        raise UsageError(f"output folder {path.parent} does not exist")


def _extension(args, scene: str) -> float:
    """The pull test's clamp displacement, m: --extension, or the scene's default."""
    return EXTENSIONS[scene] if args.extension is None else args.extension


def _drape(scene: str, fabric, args, label: str):
    from . import lab

    with Progress(label) as progress:
        irregular = getattr(args, "mesh", "structured") == "delaunay"
        if scene == "cantilever":
            geometry = scene_arguments(args, scene)
            # the default grid strip is graded for this fabric's bending length along it (a
            # strip much longer than c bends at the clamp); an even spacing asked for is kept
            graded = not irregular and args.resolution is None
            grading = lab.cantilever_grading(geometry["length"], float(lab.strip_bending_length(
                fabric, geometry["direction"]))) if graded else 0.0
            drape = lab.cantilever(fabric, **geometry, resolution=args.resolution, grading=grading,
                                   mesh="delaunay" if irregular else "grid", progress=progress)
        elif scene in EXTENSIONS:
            test = lab.tensile if scene == "tensile" else lab.bias_extension
            drape = test(fabric, **scene_arguments(args, scene), extension=_extension(args, scene),
                         resolution=args.resolution, mesh="delaunay" if irregular else "grid", progress=progress)
        else:
            drape = lab.cusick(fabric, args.specimen_diameter, args.support_diameter, args.resolution, args.seed,
                               mesh="delaunay" if irregular else "polar", progress=progress)
        drape.positions.block_until_ready()
        progress.done(drape)
    return drape


def _report(drape) -> str:
    m = drape.measures()
    if drape.kind == "cusick":
        return f"drape coefficient {m['drape_coefficient']:.3f}, {m['node_count']} nodes"
    if drape.kind in EXTENSIONS:
        angle = f", central shear angle {m['shear_angle_deg']:.2f}°" if "shear_angle_deg" in m else ""
        return f"clamp force {m['force_N']:.4g} N at {1e3 * m['extension_m']:.3g} mm extension{angle}"
    return (f"chord angle {m['chord_angle_deg']:.2f}°, tip drop {100 * m['tip_drop_m']:.2f} cm, "
            f"bending length {100 * m['bending_length_m']:.2f} cm")


def _cmd_drape(args):
    from . import lab

    out = Path(args.out)
    _check_output(out)
    fabric = fabric_from_args(args)
    irregular = args.mesh == "delaunay"
    if args.scene == "cantilever":  # check the geometry before announcing the work
        lab.cantilever_scene(**scene_arguments(args, "cantilever"), resolution=args.resolution,
                             mesh="delaunay" if irregular else "grid")
    elif args.scene in EXTENSIONS:
        geometry = scene_arguments(args, args.scene)
        if args.scene == "bias":
            lab.check_bias_specimen(geometry["length"], geometry["width"])
        lab.pull_scene(**{"direction": "bias", **geometry}, resolution=args.resolution,
                       mesh="delaunay" if irregular else "grid")
        extension = _extension(args, args.scene)
        if not 0 < extension < geometry["length"]:
            raise UsageError(f"--extension must be positive and smaller than the specimen's length "
                             f"{geometry['length']} m, got {extension}")
    else:
        lab.cusick_scene(args.specimen_diameter, args.support_diameter, args.resolution, 0.0,
                         "delaunay" if irregular else "polar")
    print(f"clothjax: {args.scene} drape of {describe(fabric)}", file=sys.stderr)
    drape = _drape(args.scene, fabric, args, args.scene)
    drape.save(out)
    print(f"{args.scene}: {_report(drape)}; wrote {out}")


GARMENT_RESOLUTION = (0.003, 0.1)
"""Particle spacings the garment command accepts, m (finer is 10⁵+ particles; coarser cannot
follow a dart or a neckline)."""


def _cmd_garment(args):
    out = Path(args.out)
    if not out.is_dir():
        raise UsageError(f"output folder {out} does not exist")
    pattern, options = sewing_request(args, args.pattern)
    sewn = sew_from_args(args, pattern, fabric_from_args(args), options)
    paths = sewn.save(out)
    r = sewn.report()
    coarse_steps = f" (and {r['coarse_newton_steps']} on the coarse mesh)" if r["coarse_newton_steps"] else ""
    print(f"{pattern.name}: {r['particles']} particles, {r['newton_steps']} Newton steps{coarse_steps} in "
          f"{r['seconds']:.0f} s; "
          f"largest seam gap {1e3 * r['largest_seam_gap_m']:.1f} mm; {100 * r['inside_2mm_fraction']:.2f} % of "
          f"particles more than 2 mm inside the body; {r['layer_crossings']} edges through another layer; "
          f"wrote {', '.join(str(p) for p in paths)}")


def describe(fabric) -> str:
    s, b = fabric.stretch.tolist(), fabric.bend.tolist()
    return (f"density {float(fabric.density):g} kg/m², stretch {s[0]:g}/{s[1]:g} N/m, shear {float(fabric.shear):g} N/m, "
            f"bend {b[0]:.3g}/{b[1]:.3g} N·m (warp/weft)")


def _cmd_fabrics(args):
    from . import named_fabrics

    for name, fabric in named_fabrics().items():
        c = fabric.bending_length.tolist()
        print(f"{name:8s} {describe(fabric)}; bending length {100 * c[0]:.2f}/{100 * c[1]:.2f} cm")


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings on the command line: one line each, without the source line they came from
    (a `GradientWarning` is raised inside a host function, whose source says nothing)."""
    print(f"clothjax: warning: {message}", file=sys.stderr if file is None else file, flush=True)


def main(argv: list[str] | None = None) -> int:
    import warnings

    with warnings.catch_warnings():  # restores the caller's warning display afterwards
        warnings.showwarning = _one_line_warning
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    try:
        args = _parser().parse_args(argv)
        return args.handler(args) or 0
    except UsageError as e:
        print(f"clothjax: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"clothjax: error: {error_message(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("clothjax: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a failed simulation: say what, no traceback
        if type(e).__name__ == "FitInterrupted":  # the checkpoint is complete
            print(f"clothjax: {e}", file=sys.stderr)
            return 130
        print(f"clothjax: failed: {error_message(e)}", file=sys.stderr)
        return 1


def run() -> None:
    """The `clothjax` command (and `python -m clothjax.cli`): `main`, then the process ends
    at once. Python's exit would then spend ~1.1 s in XLA's native destructors of the
    compiled programs (measured after a garment's sewing); nothing is left to do by then:
    `main`'s files are renamed into place and its thread and process pools joined before
    it returns. Tests and scripts call `main`, which returns."""
    import os

    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
