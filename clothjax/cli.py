"""The `clothjax` command: drape lab tests from the shell. Thin: parses, calls the library,
reports. Bad input gives one line on stderr and exit status 2; a failed simulation exit 1;
no partial output files either way."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_FABRIC = "cotton"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


class UsageError(Exception):
    """Bad command-line input (exit status 2)."""


def _floats(text: str) -> float | tuple[float, float]:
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


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _add_fabric_arguments(p: argparse.ArgumentParser) -> None:
    """The fabric: a named one, with any SI parameter overridden (start values for `fit`)."""
    p.add_argument("--fabric", default=DEFAULT_FABRIC,
                   help=f"named fabric to start from (default {DEFAULT_FABRIC}; see `clothjax fabrics`)")
    p.add_argument("--density", type=_number, help="areal density, kg/m²")
    p.add_argument("--stretch", type=_floats, help="tensile stiffness, N/m (or warp,weft)")
    p.add_argument("--shear", type=_number, help="shear stiffness, N/m")
    p.add_argument("--bend", type=_floats, help="bending rigidity, N·m (or warp,weft)")


def _add_geometry_arguments(p: argparse.ArgumentParser) -> None:
    """The lab scenes' dimensions."""
    p.add_argument("--direction", choices=["warp", "weft", "bias"], default="warp",
                   help="cantilever: grain along the strip")
    p.add_argument("--length", type=_number, default=0.15, help="cantilever overhang, m")
    p.add_argument("--width", type=_number, default=0.025, help="cantilever strip width, m")
    p.add_argument("--specimen-diameter", type=_number, default=0.30, help="Cusick specimen, m")
    p.add_argument("--support-diameter", type=_number, default=0.18, help="Cusick support disc, m")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="clothjax", description="Differentiable cloth drape tests (SI units).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    drape = sub.add_parser("drape", help="drape a fabric in a lab test and write the result")
    drape.add_argument("scene", choices=["cantilever", "cusick"])
    drape.add_argument("--out", required=True, help="output file: .h5, .obj, .ply, .stl or .png")
    _add_fabric_arguments(drape)
    drape.add_argument("--damping", type=_number, help="damping rate, 1/s (dynamics only)")
    drape.add_argument("--resolution", type=_number, help="particle spacing, m")
    drape.add_argument("--mesh", choices=["structured", "delaunay"], default="structured",
                       help="the lab's structured mesh (grid strip, polar disc) or an irregular Delaunay one")
    _add_geometry_arguments(drape)
    drape.add_argument("--seed", type=int, default=0, help="Cusick: symmetry-breaking seed")

    fit = sub.add_parser("fit", help="calibrate a fabric to a measured drape (writes .h5 + .png report)")
    fit.add_argument("scene", choices=["cantilever", "cusick"])
    fit.add_argument("--target", required=True,
                     help="measurement: scan (.ply .obj .stl .xyz .csv .h5, m) or Cusick shadow "
                          "(radii .csv/.h5, or an image with --pixel-size)")
    fit.add_argument("--out", required=True, help="fit result, .h5 (the report goes next to it as .png)")
    fit.add_argument("--free", default="bend", help="parameters to fit, comma-separated (default bend): "
                     "density, stretch, stretch_warp, stretch_weft, shear, bend, bend_warp, bend_weft")
    _add_fabric_arguments(fit)
    _add_geometry_arguments(fit)
    fit.add_argument("--pixel-size", type=_number, help="shadow image: m per pixel")
    fit.add_argument("--noise", type=_number, default=5e-4, help="measurement noise, m (default 0.5 mm)")
    fit.add_argument("--starts", type=int, default=1, help="multi-start: number of start points")
    fit.add_argument("--maxiter", type=int, default=40, help="BFGS iterations at most")
    fit.add_argument("--resume", action="store_true", help="continue an interrupted fit from its checkpoint")

    demo = sub.add_parser("demo", help="the main job on a built-in default: calibrate the example fabric")
    demo.add_argument("--out-dir", default="clothjax-demo", help="folder for the results")

    sub.add_parser("fabrics", help="list the built-in fabrics")
    return p


class _Progress:
    """Newton-step progress on stderr, at most a few lines per second."""

    def __init__(self, label: str):
        self.label, self.last, self.start = label, 0.0, time.perf_counter()

    def __call__(self, step, residual, energy, damping):
        now = time.perf_counter()
        if now - self.last > 0.5:
            self.last = now
            print(f"\r  {self.label}: Newton step {int(step):4d}, largest force {float(residual):.2e} N",
                  end="", file=sys.stderr, flush=True)

    def done(self, drape):
        print(f"\r  {self.label}: {int(drape.steps)} Newton steps in {time.perf_counter() - self.start:.1f} s"
              + " " * 20, file=sys.stderr, flush=True)


def _fabric(args):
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


def _drape(scene: str, fabric, args, label: str):
    from . import lab

    progress = _Progress(label)
    irregular = getattr(args, "mesh", "structured") == "delaunay"
    if scene == "cantilever":
        drape = lab.cantilever(fabric, args.length, args.width, args.direction, args.resolution,
                               mesh="delaunay" if irregular else "grid", progress=progress)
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
    return (f"chord angle {m['chord_angle_deg']:.2f}°, tip drop {100 * m['tip_drop_m']:.2f} cm, "
            f"bending length {100 * m['bending_length_m']:.2f} cm")


def _cmd_drape(args):
    from . import lab

    out = Path(args.out)
    _check_output(out)
    fabric = _fabric(args)
    irregular = args.mesh == "delaunay"
    if args.scene == "cantilever":  # check the geometry before announcing the work
        lab.cantilever_scene(args.length, args.width, args.direction, args.resolution,
                             "delaunay" if irregular else "grid")
    else:
        lab.cusick_scene(args.specimen_diameter, args.support_diameter, args.resolution, 0.0,
                         "delaunay" if irregular else "polar")
    print(f"clothjax: {args.scene} drape of {_describe(fabric)}", file=sys.stderr)
    drape = _drape(args.scene, fabric, args, args.scene)
    drape.save(out)
    print(f"{args.scene}: {_report(drape)}; wrote {out}")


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
    import fitting

    report, checkpoint = _fit_outputs(out)
    free = fitting.parameters.check_free(free)
    print(f"clothjax: fitting {', '.join(free)}, starting from {_describe(fabric)}", file=sys.stderr)
    result = _run_interruptible(lambda should_stop: fitting.fit_joint(
        measurements, fabric=fabric, free=free, progress=_FitProgress(free),
        checkpoint=checkpoint, resume=resume, should_stop=should_stop, **options))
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
    import fitting

    out = Path(args.out)
    _fit_outputs(out)
    fitting.parameters.check_free(args.free)
    kwargs = {"noise": args.noise}
    if args.scene == "cantilever":
        kwargs.update(length=args.length, width=args.width, direction=args.direction)
    else:
        kwargs.update(specimen_diameter=args.specimen_diameter, support_diameter=args.support_diameter)
        if args.pixel_size is not None:
            kwargs["pixel_size"] = args.pixel_size
    target = fitting.load_target(args.target, pixel_size=args.pixel_size)
    # fail on the measurement before announcing any work
    scale = args.length if args.scene == "cantilever" else args.specimen_diameter / 2
    fitting.check_units(target, scale, what=f"the {args.scene} scene")
    return _run_fit([(args.scene, target, kwargs)], _fabric(args), args.free, out, resume=args.resume,
                    starts=args.starts, maxiter=args.maxiter)


DEMO_FREE = ("bend_warp", "bend_weft")


def _cmd_demo(args) -> int:
    import fitting

    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    truth = fitting.example_fabric()
    # the lab knows the weight and (from KES-F) the in-plane stiffnesses; bending starts
    # from a generic guess
    start = truth.replace(bend=3e-5)
    print("clothjax demo: calibrating a cotton from its built-in measurements (warp and weft cantilever "
          "scans, a Cusick shadow); the first run spends a minute compiling", file=sys.stderr)
    measurements = fitting.example_measurements()
    # the strips alone fix the rigidities quickly; the joint fit with the Cusick drape then
    # starts close to its optimum (each Cusick evaluation costs a 2,142-particle drape)
    strips = [m for m in measurements if m[0] == "cantilever"]
    print("clothjax demo: 1/2 warp and weft strips", file=sys.stderr)
    start = fitting.fit_joint(strips, fabric=start, free=DEMO_FREE, progress=_FitProgress(DEMO_FREE),
                              uncertainty=False).fabric
    print("clothjax demo: 2/2 strips and Cusick drape together", file=sys.stderr)
    code = _run_fit(measurements, start, DEMO_FREE, out / "fit.h5")
    t = truth.bend.tolist()
    print(f"(the example was simulated with bend {t[0]:.3g}/{t[1]:.3g} N·m, shear {float(truth.shear):g} N/m)")
    return code


def _describe(fabric) -> str:
    s, b = fabric.stretch.tolist(), fabric.bend.tolist()
    return (f"density {float(fabric.density):g} kg/m², stretch {s[0]:g}/{s[1]:g} N/m, shear {float(fabric.shear):g} N/m, "
            f"bend {b[0]:.3g}/{b[1]:.3g} N·m (warp/weft)")


def _cmd_fabrics(args):
    from . import named_fabrics

    for name, fabric in named_fabrics().items():
        c = fabric.bending_length.tolist()
        print(f"{name:8s} {_describe(fabric)}; bending length {100 * c[0]:.2f}/{100 * c[1]:.2f} cm")


def error_message(exc: BaseException) -> str:
    """One line saying what went wrong, from an exception of the library or of JAX."""
    text = str(exc)
    for line in text.splitlines():
        line = line.strip()
        if line.startswith(("settle ", "simulate ", "equinox.EquinoxRuntimeError: ")):
            return line.removeprefix("equinox.EquinoxRuntimeError: ")
    first = next((line.strip() for line in text.splitlines() if line.strip()), type(exc).__name__)
    return first


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        commands = {"drape": _cmd_drape, "demo": _cmd_demo, "fabrics": _cmd_fabrics, "fit": _cmd_fit}
        return commands[args.command](args) or 0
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


if __name__ == "__main__":
    sys.exit(main())
