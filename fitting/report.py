"""Reporting a fit: a text summary in SI and lab units, the HDF5 record, the PNG report."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from clothjax import lab
from clothjax.drape import atomic_path, fabric_attributes
from clothjax.fabric import GRAVITY, KES_B, KES_G, KES_TENSILE_LOAD

from .terms import shadow_quantiles


def _describe_term(t) -> str:
    name = t.scene if isinstance(t.scene, str) else getattr(t.scene, "__name__", "custom scene")
    kw = dict(t.kwargs)
    extra = f" {kw['direction']}" if "direction" in kw else ""
    what = {"contour": "shadow contour", "force": f"force at {t.size} extensions",
            "angle": f"shear angle at {t.size} extensions", "length": "bending length",
            "dc": "drape coefficient", "kes": "KES " + ", ".join(_number_labels(t))}.get(t.kind, f"{t.size} points")
    return f"{name}{extra} ({what})"


NUMBER_KINDS = ("length", "kes", "dc")
"""Terms that compare a few lab numbers (plotted as measured ± sd beside the fitted values)."""


def _number_labels(t) -> list[str]:
    if t.kind == "kes":
        return list(dict(t.kwargs)["fields"])
    if t.kind == "length":
        return [f"c {dict(t.kwargs).get('direction', 'warp')}"]
    return ["DC"]


def _plot_numbers(ax, ax_r, term, drape, target, title) -> None:
    """A lab number term: measured ± its noise and the fitted value, and their residuals."""
    labels = _number_labels(term)
    k = np.arange(len(labels))
    scale, unit = (1e2, "cm") if term.kind == "length" else (1.0, {"kes": "KES units", "dc": ""}[term.kind])
    noise = np.broadcast_to(np.asarray(term.noise), np.shape(target))
    fitted = np.asarray(target) + np.asarray(term.differences(drape))
    ax.errorbar(k, scale * np.asarray(target), yerr=scale * noise, fmt="ko", ms=4, capsize=3, label="measured (± sd)")
    ax.plot(k, scale * fitted, "C1s", ms=5, label="fitted")
    ax.set_xticks(k, labels)
    ax.set_xlim(-0.7, len(labels) - 0.3)
    ax.set_ylabel(unit)
    ax.set_title(f"{title}: measured vs fitted")
    ax_r.axhline(0.0, color="0.6", lw=0.8)
    ax_r.bar(k, (fitted - np.asarray(target)) / noise, color="C1")
    ax_r.set_xticks(k, labels)
    ax_r.set_ylabel("(fitted − measured) / sd")
    ax_r.set_title("residuals")


def _amount(value: float, unit: str) -> str:
    """A residual in its unit, scaled for reading (mm for lengths)."""
    if unit == "m":
        return f"{1e3 * value:.3g} mm"
    return f"{value:.3g}" + {"deg": "°", "DC": " (DC)", "KES": " (KES units)"}.get(unit, f" {unit}")


def _lab_units(name: str, value: float, sd: float, density: float) -> str:
    field = name.split("_")[0]
    rel = sd / abs(value) if value else np.inf
    if field == "bend":
        c = (value / (density * GRAVITY)) ** (1 / 3)
        return (f"KES B {value / KES_B:.4g} ± {sd / KES_B:.2g} gf·cm²/cm, "
                f"bending length {100 * c:.3g} ± {100 * c * rel / 3:.2g} cm")
    if field == "shear":
        return f"KES G {value / KES_G:.3g} ± {sd / KES_G:.2g} gf/(cm·deg)"
    if field == "stretch":
        emt = 100 * KES_TENSILE_LOAD / value
        return f"KES EMT {emt:.3g} ± {emt * rel:.2g} %"
    if field == "density":
        return f"{1e3 * value:.4g} ± {1e3 * sd:.2g} g/m²"
    return ""


def _rows(result):
    """(label, value, stderr) per reported number: a common factor gives warp and weft rows."""
    for name in result.free:
        value, sd = np.asarray(result.values[name]), np.asarray(result.stderr[name])
        if value.ndim:
            for i, grain in enumerate(("warp", "weft")):
                yield name, f"{name}_{grain}", float(value[i]), float(sd[i])
        else:
            yield name, name, float(value), float(sd)


def _mesh_rows(result):
    """(label, value, discretisation error) per reported number."""
    for name, label, value, _ in _rows(result):
        err = np.asarray(result.discretisation[name])
        yield label, value, float(err[("warp", "weft").index(label.rsplit("_", 1)[1])] if err.ndim else err)


def summary(result) -> str:
    """The fitted parameters with ± one standard error, SI and lab units."""
    from .parameters import UNITS

    density = float(result.fabric.density)
    lines = [f"fit of {', '.join(result.free)} to {len(result.terms)} measurement(s): "
             f"{'; '.join(_describe_term(t) for t in result.terms)}",
             f"  {result.message}"]
    for name, label, value, sd in _rows(result):
        rel = f"{100 * sd / abs(value):.2g} %" if np.isfinite(sd) else "not identifiable"
        flag = "" if result.identifiable[name] else "   <- NOT IDENTIFIABLE from these data"
        lines.append(f"  {label:13s} = {value:.4g} ± {sd:.2g} {UNITS[name.split('_')[0]]} ({rel}); "
                     f"{_lab_units(name, value, sd, density)}{flag}")
    mesh = [f"{label} {100 * err / abs(value):+.2g} %" for label, value, err in _mesh_rows(result)
            if np.isfinite(err) and err != 0 and value]
    if mesh:
        lines.append(f"  mesh (discretisation) error, included in ±: {', '.join(mesh)}")
    rms = ", ".join(_amount(r, t.unit) for r, t in zip(result.rms, result.terms))
    lines.append(f"  loss {result.loss:.4g}; rms residual per measurement: {rms}; "
                 f"{result.n_evals} drapes in {result.seconds:.1f} s")
    return "\n".join(lines)


def save_h5(result, path: Path) -> Path:
    import h5py

    from clothjax import __version__

    if path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"a fit is saved as HDF5 (.h5), got {path}")
    if not path.parent.exists():
        raise FileNotFoundError(f"output folder {path.parent} does not exist")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["clothjax_version"] = __version__
        f.attrs["units"] = "SI: m, kg/m^2, N/m, N*m"
        f.attrs["free"] = ",".join(result.free)
        f.attrs["converged"] = bool(result.converged)
        f.attrs["message"] = result.message
        f.attrs["loss"] = result.loss
        f.attrs["n_evals"] = result.n_evals
        f.attrs["seconds"] = result.seconds
        for k, v in fabric_attributes(result.fabric).items():
            f.attrs[f"fabric/{k}"] = v
        for name in result.free:
            f.create_dataset(f"values/{name}", data=np.asarray(result.values[name]))
            f.create_dataset(f"discretisation/{name}", data=np.asarray(result.discretisation[name]))
            f.create_dataset(f"stderr/{name}", data=np.asarray(result.stderr[name]))
            f["values"].attrs[f"{name}/identifiable"] = result.identifiable[name]
        f.create_dataset("correlation", data=np.asarray(result.correlation))
        hist = result.history
        if hist:
            for key in hist[0]:
                f.create_dataset(f"history/{key}", data=np.array([h[key] for h in hist]))
        for i, (t, d, target, rms) in enumerate(zip(result.terms, result.drapes, result.targets, result.rms)):
            g = f.create_group(f"terms/{i}")
            g.attrs["scene"] = t.scene if isinstance(t.scene, str) else getattr(t.scene, "__name__", "custom")
            g.attrs["kwargs"] = json.dumps({k: v for k, v in t.kwargs}, default=str)
            g.attrs["kind"] = t.kind
            g.attrs["unit"] = t.unit
            g.create_dataset("noise", data=np.asarray(t.noise))
            g.attrs["rms_residual"] = rms
            g.create_dataset("target", data=np.asarray(target))
            g.create_dataset("positions", data=np.asarray(d.positions))
            g.create_dataset("faces", data=np.asarray(d.faces))
            g.create_dataset("uv", data=np.asarray(d.uv))
    return path


def _plot_readings(ax, ax_r, term, drape, target, title: str):
    """A pull test's readings against extension (measured ± noise, fitted), and their
    residuals in units of the noise."""
    e = 1e3 * np.atleast_1d(np.asarray(drape.extension))
    label = {"force": "clamp force, N", "angle": "central shear angle, degrees"}[term.kind]
    noise = np.broadcast_to(np.asarray(term.noise), np.shape(target))
    fitted = np.asarray(target) + np.asarray(term.differences(drape))
    ax.errorbar(e, target, yerr=noise, fmt="ko", ms=3, label="measured (± noise)")
    ax.plot(e, fitted, "C1s-", ms=3, label="fitted")
    ax.set_xlabel("extension, mm")
    ax.set_ylabel(label)
    ax.set_title(f"{title}: measured vs fitted")
    ax.legend(loc="best", fontsize=8)
    ax_r.axhline(0.0, color="0.6", lw=0.8)
    ax_r.plot(e, (fitted - np.asarray(target)) / noise, "C1o-", ms=3)
    ax_r.set_xlabel("extension, mm")
    ax_r.set_ylabel("(fitted − measured) / noise")
    ax_r.set_title("residuals")


def report_png(result, path: Path) -> Path:
    """Per measurement: target vs fit overlay and residual map; then the loss curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if path.suffix.lower() != ".png":
        raise ValueError(f"a fit report is a .png, got {path}")
    if not path.parent.exists():
        raise FileNotFoundError(f"output folder {path.parent} does not exist")
    n = len(result.terms)
    fig, axes = plt.subplots(n + 1, 2, figsize=(11, 3.6 * (n + 1)), squeeze=False)
    for row, (t, d, target) in enumerate(zip(result.terms, result.drapes, result.targets)):
        ax, ax_r = axes[row]
        p = np.asarray(d.positions)
        title = _describe_term(t)
        if t.kind in ("force", "angle"):
            _plot_readings(ax, ax_r, t, d, target, title)
            continue
        if t.kind in NUMBER_KINDS:
            _plot_numbers(ax, ax_r, t, d, target, title)
            ax.legend(loc="best", fontsize=8)
            continue
        res = np.asarray(t.differences(d))
        if t.kind == "contour":
            theta, r = lab.shadow_profile(d, 360)
            th, r = np.asarray(theta), np.asarray(r)
            ax.plot(np.r_[r * np.cos(th), r[0]], np.r_[r * np.sin(th), 0], "C1", label="fitted shadow")
            ax.set_aspect("equal")
            ax.set_title(f"{title}: fitted shadow (top view)")
            q = (np.arange(len(target)) + 0.5) / len(target)
            ax_r.errorbar(q, 1e3 * np.asarray(target), yerr=1e3 * float(t.noise), fmt="ko", ms=3,
                          label="measured (± noise incl. repeat spread)")
            ax_r.plot(q, 1e3 * np.asarray(shadow_quantiles(jnp.asarray(r))), "C1s-", ms=3, label="fitted")
            ax_r.plot(np.linspace(0, 1, len(r)), 1e3 * np.sort(r), "C1", lw=0.5)
            ax_r.legend(fontsize=8)
            ax_r.set_xlabel("fraction of the rim (radii sorted)")
            ax_r.set_ylabel("shadow radius, mm")
            ax_r.set_title("rotation-invariant comparison")
        else:
            # the view that shows the shape best: side for strips, top for drapes
            a, b = (0, 2) if np.ptp(p[:, 2]) > 0.5 * np.ptp(p[:, 1]) else (0, 1)
            ax.plot(1e3 * p[:, a], 1e3 * p[:, b], ".", color="C1", ms=2, alpha=0.4, label="fitted drape")
            ax.plot(1e3 * target[:, a], 1e3 * target[:, b], "k.", ms=1.5, label="measured")
            ax.set_title(f"{title}: measured vs fitted")
            sc = ax_r.scatter(1e3 * target[:, a], 1e3 * target[:, b], c=1e3 * res, s=3, cmap="viridis")
            fig.colorbar(sc, ax=ax_r, label="distance to fitted surface, mm")
            ax_r.set_title("residual map")
            for axis in (ax, ax_r):
                axis.set_aspect("equal", adjustable="datalim")
                axis.set_xlabel("xyz"[a] + ", mm")
                axis.set_ylabel("xyz"[b] + ", mm")
        ax.legend(loc="best", fontsize=8)
    ax_l, ax_t = axes[n]
    losses_seen = np.array([h["loss"] for h in result.history if h["loss"] < 1e12])
    if losses_seen.size:
        ax_l.semilogy(np.arange(1, losses_seen.size + 1), losses_seen, "o-", ms=3)
    ax_l.set_xlabel("evaluation")
    ax_l.set_ylabel("loss")
    ax_l.set_title("loss")
    ax_t.axis("off")
    ax_t.text(0, 1, summary(result), va="top", family="monospace", fontsize=7, wrap=True)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


__all__ = ["report_png", "save_h5", "summary"]
