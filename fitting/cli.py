"""The `clothjax fit` and `clothjax demo` subcommands: calibration from the shell.

Registered with the `clothjax` command through the entry-point group "clothjax.commands"
(see `clothjax.cli`), so that the simulator never imports the fitting package. Thin like
the rest of the command: parses, calls `fitting`, reports; same exit statuses (2 bad input,
1 failed simulation, 3 a fit that did not converge, 130 interrupted with its checkpoint kept).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from clothjax.cli import (SCENES, UsageError, add_engine_arguments, add_fabric_arguments, add_geometry_arguments,
                          add_sewing_arguments, describe, engine_from_args, fabric_from_args, floats, number,
                          results_path, scene_arguments, sew_from_args, sewing_defaults, sewing_request)


def register(sub) -> None:
    """Add `fit` and `demo` to the `clothjax` command's subparsers."""
    fit = sub.add_parser("fit", help="calibrate a fabric to a measured drape (writes .h5 + .png report)")
    fit.add_argument("scene", choices=SCENES + ("kes", "garment"), nargs="?",
                     help="the test; kes: Kawabata readings compared with the fabric itself (--kes-b, --kes-g); "
                          "garment: a garment sewn from --pattern in the start fabric, against its scan "
                          "(--target: registered, or a point cloud)")
    fit.add_argument("--batch", metavar="MEASUREMENTS.csv",
                     help="fit many fabrics: one row per fabric, columns scene and this command's options "
                          "(target, free, bending_length, dc, density, ...); in parallel (--engine, --workers), "
                          "resumable, into --out with a summary CSV beside it")
    fit.add_argument("--target",
                     help="measurement: scan (.ply .obj .stl .xyz .csv .h5, m; of a pulled specimen with "
                          "--extension) or Cusick shadow (radii .csv/.h5, or an image with --pixel-size)")
    fit.add_argument("--force-extension", metavar="FILE",
                     help="tensile or bias: the testing machine's record, two columns extension (m) and "
                          "force (N) in .csv/.txt, or datasets extension and force in .h5")
    fit.add_argument("--shear-angles", metavar="FILE",
                     help="bias: central shear angles, two columns extension (m) and angle (degrees)")
    fit.add_argument("--extension", type=number, help="tensile or bias: the extension (m) at which --target was scanned")
    fit.add_argument("--force-noise", type=number, default=0.005,
                     help="noise of each force reading, relative (default 0.005: a class 0.5 machine)")
    fit.add_argument("--angle-noise", type=number, default=1.0, help="noise of the shear angles, degrees (default 1)")
    fit.add_argument("--bending-length", type=floats, metavar="C[,C_WEFT]",
                     help="cantilever: measured bending length(s), m (ASTM D1388: half the overhang at 41.5°), "
                          "one value or warp,weft")
    fit.add_argument("--bending-length-sd", type=number, default=5e-4, help="its standard error, m (default 0.5 mm)")
    fit.add_argument("--dc", type=number, help="cusick: measured drape coefficient, in (0, 1)")
    fit.add_argument("--nodes", type=int, help="cusick: counted nodes (folds) of that drape, at least 3")
    fit.add_argument("--dc-sd", type=number, default=0.01, help="standard error of --dc (default 0.01)")
    fit.add_argument("--kes-b", type=floats, metavar="B[,B_WEFT]", help="kes: KES-FB2 bending rigidity, gf·cm²/cm")
    fit.add_argument("--kes-g", type=number, help="kes: KES-FB1 shear stiffness, gf/(cm·deg)")
    fit.add_argument("--kes-sd", type=number, default=0.05, help="relative standard error of the KES readings "
                                                                 "(default 0.05)")
    fit.add_argument("--out", required=True, help="fit result, .h5 (the report goes next to it as .png)")
    fit.add_argument("--free", default="bend", help="parameters to fit, comma-separated (default bend): "
                     "density, stretch, stretch_warp, stretch_weft, shear, bend, bend_warp, bend_weft")
    add_fabric_arguments(fit)
    add_geometry_arguments(fit)
    fit.add_argument("--pixel-size", type=number, help="shadow image: m per pixel")
    fit.add_argument("--noise", type=number, default=5e-4, help="measurement noise, m (default 0.5 mm)")
    fit.add_argument("--starts", type=int, default=1, help="multi-start: number of start points")
    fit.add_argument("--maxiter", type=int, default=40, help="BFGS iterations at most")
    fit.add_argument("--resume", action="store_true", help="continue an interrupted fit from its checkpoint")
    fit.add_argument("--pattern", help="garment: a shipped garment (skirt, shirt, dress) or a GarmentCode "
                                       "specification (.json); --target is its scan: registered to the mesh "
                                       "that `clothjax garment` writes for the same pattern and options "
                                       "(one point per particle, in its order), or a point cloud of more "
                                       "points anywhere on the garment, registered by the fit (.h5 'points' "
                                       "or 'positions', .csv, .xyz)")
    add_sewing_arguments(fit)
    fit.set_defaults(handler=_cmd_fit)

    add_engine_arguments(fit)
    demo = sub.add_parser("demo", help="the main job on a built-in default: calibrate the example fabric")
    demo.add_argument("--out-dir", default="clothjax-demo", help="folder for the results")
    demo.set_defaults(handler=_cmd_demo)


class _FitProgress:
    """One line per loss evaluation on stderr."""

    def __init__(self, free):
        self.free, self.start = free, time.perf_counter()

    def __call__(self, record):
        values = ", ".join(f"{k.split('_N')[0].split('_kg')[0]} {v:.4g}" for k, v in record.items()
                           if any(k.startswith(f.split("_")[0]) for f in self.free) and k != "loss")
        loss = record["loss"]
        loss = "drape did not settle" if loss >= 1e12 else f"loss {loss:.5g}"
        print(f"  eval {record['eval']:3d}: {loss}; {values}  [{time.perf_counter() - self.start:.0f} s]",
              file=sys.stderr, flush=True)


def _run_interruptible(fn):
    """Run fn(should_stop) in a worker thread; SIGINT/SIGTERM ask it to stop at the next
    evaluation (JAX computations cannot be interrupted from the main thread otherwise)."""
    import signal
    import threading

    stop = threading.Event()
    outcome = {}

    def work():
        try:
            outcome["value"] = fn(stop.is_set)
        except BaseException as e:  # re-raised in the main thread
            outcome["error"] = e

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in handlers:
        signal.signal(sig, lambda *_: stop.set())
    try:
        worker = threading.Thread(target=work, daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(0.2)
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def _fit_outputs(out: Path) -> tuple[Path, Path]:
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise UsageError(f"the fit result is written as HDF5: --out must end in .h5, got {out}")
    if not out.parent.is_dir():
        raise UsageError(f"output folder {out.parent} does not exist")
    return out.with_suffix(".png"), out.with_name(out.stem + ".checkpoint.h5")


def _run_fit(measurements, fabric, free, out: Path, resume=False, **options) -> int:
    from . import fit_joint, parameters

    report, checkpoint = _fit_outputs(out)
    free = parameters.check_free(free)
    print(f"clothjax: fitting {', '.join(free)}, starting from {describe(fabric)}", file=sys.stderr)
    result = _run_interruptible(lambda should_stop: fit_joint(
        measurements, fabric=fabric, free=free, progress=_FitProgress(free),
        checkpoint=checkpoint, resume=resume, should_stop=should_stop, **options))
    return _finish_fit(result, out, report, checkpoint)


def _finish_fit(result, out: Path, report: Path, checkpoint: Path) -> int:
    """Write the fit and its report, print the summary; exit status 3 if it did not converge."""
    result.save(out)
    result.report(report)
    checkpoint.unlink(missing_ok=True)
    print(result.summary())
    print(f"wrote {out} and {report}")
    if not result.converged:
        print(f"clothjax: warning: the fit {result.message}", file=sys.stderr)
        return 3
    return 0


def _cmd_fit(args) -> int:
    if args.batch:
        return _cmd_fit_batch(args)
    if args.scene is None:
        raise UsageError("fit needs the test (cantilever, cusick, tensile, bias or kes), or --batch MEASUREMENTS.csv")
    if args.engine != "local" or args.workers is not None or args.scheduler:
        raise UsageError("--engine, --workers and --scheduler are for --batch fits")
    out = Path(args.out)
    _fit_outputs(out)
    measurements, fabric = fit_request(args)
    return _run_fit(measurements, fabric, args.free, out, resume=args.resume,
                    starts=args.starts, maxiter=args.maxiter)


def fit_request(args) -> tuple[list, object]:
    """The (measurements, start fabric) a parsed `clothjax fit` command asks for, checked
    (`UsageError`, `ValueError`) before any work. One source for single and batch fits."""
    from . import check_units, load_target, parameters
    from .targets import read_readings
    from .terms import _scene_scale

    parameters.check_free(args.free)
    pull = args.scene in ("tensile", "bias")
    if not pull and (args.force_extension or args.shear_angles or args.extension is not None):
        raise UsageError(f"--force-extension, --shear-angles and --extension are for the tensile and bias tests, "
                         f"not {args.scene}")
    if args.shear_angles and args.scene != "bias":
        raise UsageError("--shear-angles are a bias-extension measurement")
    numbers = _lab_numbers(args)
    if args.scene == "kes" and args.target:
        raise UsageError("the kes scene takes KES readings (--kes-b, --kes-g), not a --target")
    if not (args.target or args.force_extension or args.shear_angles or numbers):
        more = {"cantilever": " or --bending-length", "cusick": " or --dc"}.get(args.scene, "")
        raise UsageError("nothing to fit: " + ("give --kes-b and/or --kes-g" if args.scene == "kes" else
                         "give --target" + (", --force-extension or --shear-angles" if pull else more)))
    if pull and args.target and args.extension is None:
        raise UsageError("a scan of a pulled specimen (--target) needs the --extension (m) it was taken at")
    for name, value in (("--force-noise", args.force_noise), ("--angle-noise", args.angle_noise),
                        ("--noise", args.noise)):
        if not (value > 0 and value < float("inf")):
            raise UsageError(f"{name} must be a positive number, got {value}")
    _check_sewing_options(args)
    if args.scene == "garment":
        return _garment_request(args)
    geometry = {} if args.scene == "kes" else scene_arguments(args, args.scene)
    measurements = []
    if numbers is not None:
        # a bending length sets each strip's overhang and grain itself
        kwargs = {"width": geometry["width"]} if args.scene == "cantilever" else dict(geometry)
        measurements.append((args.scene, numbers, kwargs))
    # fail on the measurements before announcing any work
    if args.target:
        kwargs = {**geometry, "noise": args.noise}
        if args.pixel_size is not None and args.scene == "cusick":
            kwargs["pixel_size"] = args.pixel_size
        if pull:
            kwargs["extension"] = args.extension
        target = load_target(args.target, pixel_size=args.pixel_size)
        check_units(target, _scene_scale(args.scene, geometry, None), what=f"the {args.scene} scene")
        measurements.append((args.scene, target, kwargs))
    if args.force_extension:
        measurements.append((args.scene, read_readings(args.force_extension, "force"),
                             {**geometry, "relative_noise": args.force_noise}))
    if args.shear_angles:
        measurements.append((args.scene, read_readings(args.shear_angles, "angle"),
                             {**geometry, "noise": args.angle_noise}))
    return measurements, fabric_from_args(args)


def _check_sewing_options(args) -> None:
    """Refuse the garment scene's options (--pattern and the sewing options, given: not at
    their defaults) with another scene, and lab geometry with it."""
    if args.scene == "garment":
        for name in ("length", "width"):
            if getattr(args, name) is not None:
                raise UsageError(f"--{name} is a lab specimen's; the garment's size comes from its --pattern")
        return
    for name, unset in {"pattern": None, **sewing_defaults()}.items():
        if getattr(args, name, unset) != unset:
            raise UsageError(f"--{name.replace('_', '-')} is for the garment scene, not {args.scene}")


def _garment_request(args) -> tuple[list, object]:
    """`fit_request` for the garment scene: the scan is read first, then the garment is sewn
    in the start fabric (minutes) and the scan checked against its mesh."""
    from clothjax import garment

    from . import load_target
    from .targets import PointCloud

    if args.pattern is None:
        raise UsageError("fit garment needs --pattern: a shipped garment (skirt, shirt, dress) or a GarmentCode .json")
    target = load_target(args.target)  # given: fit_request has checked that there is something to fit
    if not isinstance(target, PointCloud):
        raise UsageError(f"a garment is fitted to a 3D scan (points), not to a shadow contour: {args.target}")
    pattern, options = sewing_request(args, args.pattern)
    fabric = fabric_from_args(args)
    # the mesh `sew` will make (in a second, before minutes of sewing; `GarmentSetup` checks the sewn one)
    n = garment.mesh_pattern(pattern, options["resolution"], symmetric=options["symmetric"]).n_particles
    if len(target.points) < n:
        raise UsageError(f"the scan {args.target} has {len(target.points)} points; the {pattern.name} at "
                         f"{100 * options['resolution']:g} cm has {n} particles: a garment scan is either "
                         "registered to that mesh (one point per particle, in its order, as `clothjax garment` "
                         "writes it) or a point cloud of at least as many points, which the fit registers")
    sewn = sew_from_args(args, pattern, fabric, options)
    if len(target.points) > n:  # `GarmentSetup.from_sewn` registers it, as it tells by the count
        print(f"the scan's {len(target.points)} points are not one per particle of the {pattern.name} at "
              f"{100 * options['resolution']:g} cm ({n}): registering them to the sewn garment",
              file=sys.stderr, flush=True)
    return [("garment", target, {"garment": sewn, "noise": args.noise})], fabric


def _lab_numbers(args):
    """The lab numbers given on the command line as a `fitting` target (or None); flags that
    do not belong to the scene are refused."""
    from .targets import KES, BendingLength, DrapeCoefficient
    from .terms import check_overhangs

    given = {"cantilever": args.bending_length is not None, "cusick": args.dc is not None or args.nodes is not None,
             "kes": args.kes_b is not None or args.kes_g is not None}
    flags = {"cantilever": "--bending-length", "cusick": "--dc and --nodes", "kes": "--kes-b and --kes-g"}
    for scene, present in given.items():
        if present and scene != args.scene:
            raise UsageError(f"{flags[scene]} are for the {scene} scene, not {args.scene}")
    if args.scene == "cantilever" and given["cantilever"]:  # its strips' overhangs and grains are its own
        target = BendingLength.of(args.bending_length, sd=args.bending_length_sd)
        check_overhangs(target)  # before any work is announced
        return target
    if args.scene == "cusick" and given["cusick"]:
        if args.dc is None:
            raise UsageError("--nodes needs the --dc it was counted with")
        return DrapeCoefficient(args.dc, args.nodes, args.dc_sd)
    if args.scene == "kes" and given["kes"]:
        return KES(B=args.kes_b, G=args.kes_g, relative_sd=args.kes_sd)
    return None


def _cmd_demo(args) -> int:
    from . import example_fabric, example_measurements
    from .examples import FIVE, fit_five

    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    truth = example_fabric()
    # the lab knows the fabric's weight; everything else starts from generic guesses
    start = truth.replace(stretch=truth.stretch * 0 + 1e4, shear=truth.shear * 0 + 150.0, bend=truth.bend * 0 + 3e-5)
    print("clothjax demo: calibrating a cotton's five stiffnesses from its built-in measurements (warp and "
          "weft tensile tests, a bias-extension test, warp and weft cantilever scans, a Cusick shadow); "
          "the first run spends a few minutes compiling", file=sys.stderr)
    report, checkpoint = _fit_outputs(out / "fit.h5")
    result = _run_interruptible(lambda should_stop: fit_five(
        example_measurements(), start, progress=_FitProgress(FIVE),
        stage=lambda i, text: print(f"clothjax demo: {i}/3 {text}", file=sys.stderr),
        checkpoint=checkpoint, should_stop=should_stop))
    code = _finish_fit(result, out / "fit.h5", report, checkpoint)
    s, b = truth.stretch.tolist(), truth.bend.tolist()
    print(f"(the example was simulated with stretch {s[0]:g}/{s[1]:g} N/m, shear {float(truth.shear):g} N/m, "
          f"bend {b[0]:.3g}/{b[1]:.3g} N·m)")
    return code


def _cmd_fit_batch(args) -> int:
    from clothjax import sweep

    from .batch import batch_spec, fit_option_defaults

    if args.scene is not None:
        raise UsageError("--batch takes each fabric's test from its row's scene column, not from the command")
    given = [dest for dest, default in fit_option_defaults().items() if getattr(args, dest) != default]
    if given:  # silently ignored, they would mislead
        raise UsageError(f"with --batch the fit options come from the rows: make --{given[0].replace('_', '-')} "
                         "a column of the CSV")
    out = results_path(args.out, "fit --batch")
    engine = engine_from_args(args)
    spec = batch_spec(args.batch)
    print(f"clothjax: batch of {len(spec)} fits from {args.batch} ({engine.describe()})"
          f"{'; resuming ' + str(out) if out.exists() else ''}", file=sys.stderr)
    summary = sweep.run_sweep(spec, out, engine, retry_failed=False)
    table = sweep.export_csv(out)
    failed = f", {summary['failed']} failed (see {table})" if summary["failed"] else ""
    print(f"fit: {summary['done']} of {summary['tasks']} fits done{failed}; ran {summary['ran']} in "
          f"{summary['seconds']:.1f} s; wrote {out} and {table}")
    return 0
