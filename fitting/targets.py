"""Fabric measurements that the fitting code fits against, read and validated.

Shapes, in metres:

- `PointCloud`: surface points from a 3D scan (unordered, usually partial).
- `ShadowContour`: the outline of a Cusick drape's shadow, as polar radii about the
  support axis (what a drape meter photographs).

And the readings of the tensile and bias-extension tests:

- `ForceExtension`: a testing machine's record, clamp displacements (m) and forces (N).
- `ShearAngles`: the central shear angle of a bias-extension specimen (degrees, measured
  on a photograph) at clamp displacements (m).

And the numbers labs report:

- `BendingLength`: the cantilever test's bending lengths per grain (m).
- `KES`: Kawabata readings, bending rigidity B and shear stiffness G in KES units.
- `DrapeCoefficient`: the Cusick test's drape coefficient and node count.

`load_target` turns whatever a lab hands over (arrays, trimesh objects, mesh/point files,
text tables, HDF5 files, shadow photographs) into one of these; `check_units` catches
targets recorded in millimetres or centimetres before they silently wreck a fit.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["BendingLength", "DrapeCoefficient", "ForceExtension", "KES", "LAB_NUMBERS", "PointCloud", "ShadowContour", "ShearAngles", "check_units", "load_target",
           "read_readings"]

TWO_PI = 2.0 * math.pi
MESH_FORMATS = (".ply", ".obj", ".stl", ".off", ".glb")
TEXT_FORMATS = (".xyz", ".txt", ".csv", ".pts")
HDF5_FORMATS = (".h5", ".hdf5")
IMAGE_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
FORMATS = MESH_FORMATS + TEXT_FORMATS + HDF5_FORMATS + IMAGE_FORMATS
NEEDS_PIXEL_SIZE = "a shadow image needs its pixel size (m per pixel)"


def frozen_array(a: np.ndarray) -> np.ndarray:
    """A read-only float64 copy, so that a frozen target really cannot change under a fit."""
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True)
class PointCloud:
    """Measured surface points (a 3D scan), m.

    points: (M, 3) float64, M >= 3, unordered; partial coverage is normal.
    """

    points: np.ndarray

    def __post_init__(self):
        try:
            p = np.asarray(self.points, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("target points are not numeric") from None
        if p.size == 0:
            raise ValueError("target is empty (no points)")
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"target points must be an (M, 3) array, got shape {p.shape}")
        if p.shape[0] < 3:
            raise ValueError(f"target needs at least 3 points, got {p.shape[0]}")
        bad = int(np.count_nonzero(~np.isfinite(p)))
        if bad:
            raise ValueError(f"target points contain {bad} NaN/inf values")
        object.__setattr__(self, "points", frozen_array(p))


@dataclasses.dataclass(frozen=True)
class ShadowContour:
    """The shadow outline of a Cusick drape as polar radii about the support axis.

    theta: (K,) angles in radians, counter-clockwise seen from above; any order and range
    on input, stored sorted in [0, 2π). radius: (K,) distance from the axis, m, > 0.
    K >= 8 distinct angles (angles equal modulo 2π are merged by averaging their radii).
    """

    theta: np.ndarray
    radius: np.ndarray

    def __post_init__(self):
        theta, radius = np.asarray(self.theta, dtype=np.float64), np.asarray(self.radius, dtype=np.float64)
        if theta.ndim != 1 or theta.shape != radius.shape:
            raise ValueError(f"shadow contour theta and radius must be 1-D of the same length, "
                             f"got shapes {theta.shape} and {radius.shape}")
        bad = int(np.count_nonzero(~np.isfinite(theta)) + np.count_nonzero(~np.isfinite(radius)))
        if bad:
            raise ValueError(f"shadow contour contains {bad} NaN/inf values")
        if np.any(radius <= 0):
            raise ValueError(f"shadow radii must be positive ({np.count_nonzero(radius <= 0)} are <= 0)")
        theta = np.mod(theta, TWO_PI)
        theta[theta >= TWO_PI] = 0.0  # mod of a tiny negative angle can round up to exactly 2π
        # A closed outline often lists its first angle again at 2π: merge, don't reject.
        theta, inverse = np.unique(theta, return_inverse=True)
        radius = np.bincount(inverse, weights=radius) / np.bincount(inverse)
        if theta.size < 8:
            raise ValueError(f"a shadow contour needs at least 8 distinct angles, got {theta.size}")
        object.__setattr__(self, "theta", frozen_array(theta))
        object.__setattr__(self, "radius", frozen_array(radius))

    def resample(self, n: int = 360) -> np.ndarray:
        """Radius (m) at θ_k = 2π k / n, k = 0..n-1, by periodic linear interpolation; shape (n,)."""
        return np.interp(TWO_PI * np.arange(n) / n, self.theta, self.radius, period=TWO_PI)

    @classmethod
    def from_radii(cls, radius) -> ShadowContour:
        """Radii (m) at K equally spaced angles θ_k = 2π k / K starting at 0."""
        radius = np.asarray(radius, dtype=np.float64)
        return cls(theta=TWO_PI * np.arange(radius.size) / max(radius.size, 1), radius=radius)

    @classmethod
    def from_image(cls, image, pixel_size: float, center: tuple[float, float] | None = None,
                   n_angles: int = 360) -> ShadowContour:
        """The contour of a drape-meter shadow image.

        image: (H, W) bool (True = shadow), or (H, W) grey / (H, W, 3|4) RGB(A) array.
        Convention: the shadow is always the *dark* class. Grey and colour images are split
        at the midpoint between their darkest and lightest luminance (transparent pixels
        count as white); the dark class is the shadow even when it covers most of the
        picture (a light blob on a dark ground gives a shadow reaching the image edge).
        pixel_size: m per pixel. center: (x = column, y = row) in pixels, pixel centres at
        integer coordinates; default the centroid of the shadow pixels.
        Along each of `n_angles` rays from the centre, the radius is the outermost place
        where the shadow ends (holes inside the shadow are ignored). Rows run downwards,
        so x = (col - cx) * pixel_size, y = (cy - row) * pixel_size: angles are
        counter-clockwise as seen from above.
        """
        from scipy.ndimage import map_coordinates

        if not (isinstance(pixel_size, (int, float, np.number)) and math.isfinite(pixel_size) and pixel_size > 0):
            raise ValueError(f"pixel size must be a positive number of m per pixel, got {pixel_size!r}")
        darkness = shadow_darkness(np.asarray(image))
        shadow = darkness > 0.5
        if not shadow.any():
            raise ValueError("the image has no shadow pixels")
        if center is None:
            rows, cols = np.nonzero(shadow)
            cx, cy = float(cols.mean()), float(rows.mean())
        else:
            cx, cy = (float(c) for c in center)
        h, w = shadow.shape
        step = 0.25  # pixels: fine enough that no one-pixel spike of shadow is stepped over
        reach = math.hypot(max(cx, w - 1 - cx), max(cy, h - 1 - cy)) + 2.0
        s = np.arange(0.0, reach + step, step)
        theta = TWO_PI * np.arange(n_angles) / n_angles
        radius = np.empty(n_angles)
        for chunk in np.array_split(np.arange(n_angles), max(1, n_angles * s.size // 2_000_000)):
            t = theta[chunk, None]
            # Interpolating the darkness (not the thresholded mask) puts the edge of an
            # anti-aliased or blurred photograph at sub-pixel accuracy.
            d = map_coordinates(darkness, [cy - s * np.sin(t), cx + s * np.cos(t)], order=1, cval=0.0)
            dark = d > 0.5
            if not dark.any(axis=1).all():
                raise ValueError("some rays from the centre meet no shadow: is the centre inside the shadow?")
            last = s.size - 1 - np.argmax(dark[:, ::-1], axis=1)  # the outermost shadow sample
            rows = np.arange(len(chunk))
            d_in, d_out = d[rows, last], d[rows, np.minimum(last + 1, s.size - 1)]
            frac = np.where(d_in > d_out, (d_in - 0.5) / np.maximum(d_in - d_out, 1e-12), 0.5)
            radius[chunk] = s[last] + step * np.clip(frac, 0.0, 1.0)
        return cls(theta=theta, radius=radius * pixel_size)


def _readings(extension, values, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated (K,) extensions (m) and readings of a pull test, sorted by extension."""
    try:
        e = np.atleast_1d(np.asarray(extension, dtype=np.float64))
        v = np.atleast_1d(np.asarray(values, dtype=np.float64))
    except (TypeError, ValueError):
        raise ValueError(f"{what} readings must be numbers") from None
    if e.ndim != 1 or e.shape != v.shape or e.size == 0:
        raise ValueError(f"{what}: extensions and readings must be 1-D of one length, got shapes {e.shape} and {v.shape}")
    if not np.all(np.isfinite(e)) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} readings contain NaN or infinite values")
    if np.any(e <= 0):
        raise ValueError(f"{what}: extensions must be positive clamp displacements in m, got {e.min():g}")
    if len(np.unique(e)) != e.size:
        raise ValueError(f"{what}: an extension is listed twice")
    order = np.argsort(e)
    return frozen_array(e[order]), frozen_array(v[order])


@dataclasses.dataclass(frozen=True)
class ForceExtension:
    """A tensile or bias-extension test's record: the clamp force at each clamp displacement.

    extension: (K,) m, > 0, distinct (stored ascending). force: (K,) N, finite (the pull
    on the moving clamp, positive in tension)."""

    extension: np.ndarray
    force: np.ndarray

    def __post_init__(self):
        e, f = _readings(self.extension, self.force, "force-extension")
        object.__setattr__(self, "extension", e)
        object.__setattr__(self, "force", f)


@dataclasses.dataclass(frozen=True)
class ShearAngles:
    """Central-zone shear angles of a bias-extension specimen (e.g. from photographs).

    extension: (K,) m, > 0, distinct (stored ascending). angle: (K,) degrees, finite."""

    extension: np.ndarray
    angle: np.ndarray

    def __post_init__(self):
        e, a = _readings(self.extension, self.angle, "shear-angle")
        if np.any(np.abs(a) >= 90):
            raise ValueError(f"shear angles must be in degrees between -90 and 90, got {np.abs(a).max():g}")
        object.__setattr__(self, "extension", e)
        object.__setattr__(self, "angle", a)


# ------------------------------------------------------------------------------ lab numbers
def _positive(value, field: str, unit: str, allow_none: bool = True) -> float | None:
    """A positive finite float (or None), else a ValueError naming the field."""
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{field} must be a number in {unit}, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{field} must be positive and finite, in {unit}, got {v:g}")
    return v


def _per_grain(value, field: str, unit: str) -> tuple[float | None, float | None]:
    """(warp, weft) from a number, a pair, or None; each positive and finite (or None)."""
    if value is None:
        return None, None
    values = np.atleast_1d(np.asarray(value, dtype=object))
    if values.ndim != 1 or values.size not in (1, 2):
        raise ValueError(f"{field} must be one value or a (warp, weft) pair, in {unit}")
    if values.size == 1:
        v = _positive(values[0], field, unit)
        return v, v
    return _positive(values[0], f"{field} (warp)", unit), _positive(values[1], f"{field} (weft)", unit)


BENDING_LENGTH_NOISE = 5e-4
"""Default standard error of a bending length, m: the overhang is read to the nearest
millimetre (ASTM D1388), half a millimetre on c = overhang / 2, and specimens differ more."""


@dataclasses.dataclass(frozen=True)
class BendingLength:
    """Bending lengths from the cantilever test (ASTM D1388 / ISO 9073-7 / BS 3356), m.

    A strip slid over the edge until its tip meets the 41.5° line has an overhang of two
    bending lengths: c = overhang / 2. warp, weft: c of strips cut along each (either may
    be None; a single number for `c` means both). sd: standard error of each value, m
    (default `BENDING_LENGTH_NOISE`)."""

    warp: float | None = None
    weft: float | None = None
    sd: float = BENDING_LENGTH_NOISE

    def __post_init__(self):
        object.__setattr__(self, "warp", _positive(self.warp, "bending length (warp)", "m"))
        object.__setattr__(self, "weft", _positive(self.weft, "bending length (weft)", "m"))
        object.__setattr__(self, "sd", _positive(self.sd, "bending length sd", "m", allow_none=False))
        if self.warp is None and self.weft is None:
            raise ValueError("a bending length needs a warp or a weft value (m)")
        for name in ("warp", "weft"):
            c = getattr(self, name)
            if c is not None and c > 0.5:
                raise ValueError(f"bending length ({name}) {c:g} m is not a fabric's (about 1-10 cm): give it in metres")

    @classmethod
    def of(cls, value, sd: float = BENDING_LENGTH_NOISE) -> "BendingLength":
        """From one number (both grains) or a (warp, weft) pair, m."""
        warp, weft = _per_grain(value, "bending length", "m")
        return cls(warp, weft, sd)

    def grains(self) -> list[tuple[str, float]]:
        """(direction, c) of each value given."""
        return [(g, c) for g, c in (("warp", self.warp), ("weft", self.weft)) if c is not None]


KES_NOISE = 0.05
"""Default relative standard error of a KES-F reading: specimens of one fabric differ by
about 5 % in KES-FB1/FB2 values."""


@dataclasses.dataclass(frozen=True)
class KES:
    """Kawabata (KES-F) readings in their own units: B (KES-FB2 bending rigidity,
    gf·cm²/cm, one value or (warp, weft)) and/or G (KES-FB1 shear stiffness,
    gf/(cm·degree)). relative_sd: their standard errors, as a fraction of each reading
    (default `KES_NOISE`)."""

    B: object = None
    G: float | None = None
    relative_sd: float = KES_NOISE

    def __post_init__(self):
        if self.B is not None:
            object.__setattr__(self, "B", _per_grain(self.B, "KES B", "gf·cm²/cm"))
        object.__setattr__(self, "G", _positive(self.G, "KES G", "gf/(cm·deg)"))
        object.__setattr__(self, "relative_sd", _positive(self.relative_sd, "KES relative_sd", "a fraction",
                                                          allow_none=False))
        if self.B is None and self.G is None:
            raise ValueError("a KES reading needs B or G")


DRAPE_COEFFICIENT_NOISE = 0.01
"""Default standard error of a measured drape coefficient: drape meters repeat to about
±0.01 on one specimen (the spread between fold patterns is added by the fit)."""


@dataclasses.dataclass(frozen=True)
class DrapeCoefficient:
    """A Cusick drape test's numbers (BS 5058 / ISO 9073-9): the drape coefficient dc in
    (0, 1) and, if counted, the number of nodes (folds, at least 3). sd: the standard
    error of dc (default `DRAPE_COEFFICIENT_NOISE`; the fit adds the spread of DC between
    the fold patterns one fabric forms)."""

    dc: float
    nodes: int | None = None
    sd: float = DRAPE_COEFFICIENT_NOISE

    def __post_init__(self):
        try:
            dc = float(self.dc)
        except (TypeError, ValueError):
            raise ValueError(f"drape coefficient must be a number between 0 and 1, got {self.dc!r}") from None
        if not (math.isfinite(dc) and 0 < dc < 1):
            raise ValueError(f"drape coefficient must be between 0 and 1 (exclusive), got {dc:g}")
        nodes = self.nodes
        if nodes is not None:
            if isinstance(nodes, bool) or not float(nodes).is_integer():
                raise ValueError(f"node count must be a whole number, got {nodes!r}")
            nodes = int(nodes)
            if nodes < 3:
                raise ValueError(f"node count must be at least 3 (a Cusick drape has 3 or more folds), got {nodes}")
        object.__setattr__(self, "dc", dc)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "sd", _positive(self.sd, "drape coefficient sd", "DC units", allow_none=False))


LAB_NUMBERS = (BendingLength, KES, DrapeCoefficient)


def read_readings(path, kind: str = "force") -> ForceExtension | ShearAngles:
    """A pull test's readings from a two-column text table (.csv, .txt: extension in m,
    then force in N or shear angle in degrees; header lines skipped) or an HDF5 file
    (datasets 'extension' and 'force' or 'shear_angle'). `kind`: "force" or "angle"."""
    if kind not in ("force", "angle"):
        raise ValueError(f"kind must be 'force' or 'angle', got {kind!r}")
    cls, column = (ForceExtension, "force") if kind == "force" else (ShearAngles, "shear_angle")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix in HDF5_FORMATS:
            import h5py

            with h5py.File(path, "r") as f:
                if "extension" not in f or column not in f:
                    raise NoTarget(f"{path} needs datasets 'extension' and {column!r}")
                e, v = f["extension"][...], f[column][...]
        elif suffix in (".csv", ".txt"):
            table = read_table(path)["array"]
            if table.ndim != 2 or table.shape[1] != 2:
                raise NoTarget(f"{path} must have two columns (extension m, {'force N' if kind == 'force' else 'angle deg'})")
            e, v = table[:, 0], table[:, 1]
        else:
            raise NoTarget(f"unknown readings format {suffix!r} for {path}: use .csv, .txt or .h5")
    except NoTarget as e:
        raise ValueError(str(e)) from None
    except Exception as e:  # noqa: BLE001 - one line for the user
        raise ValueError(f"cannot read {path}: {str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__}") from None
    try:
        return cls(e, v)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def shadow_darkness(image: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1]: 1 for shadow, 0 for background, threshold at 0.5."""
    if image.dtype == bool and image.ndim == 2:
        return image.astype(np.float64)
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))):
        raise ValueError(f"a shadow image must be (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    scale = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else 1.0
    img = image.astype(np.float64) / scale
    if img.ndim == 3:
        lum = img[..., :3] @ np.array([0.299, 0.587, 0.114])
        if img.shape[2] == 4:
            lum = img[..., 3] * lum + (1.0 - img[..., 3])  # composite over white
    else:
        lum = img
    lo, hi = float(np.min(lum)), float(np.max(lum))
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo <= 0:
        raise ValueError("the shadow image has no contrast (or contains NaN): cannot find the shadow")
    return (hi - lum) / (hi - lo)


def load_target(obj, *, pixel_size: float | None = None, center=None) -> PointCloud | ShadowContour:
    """Anything a lab hands us -> `PointCloud` or `ShadowContour` (m).

    - PointCloud / ShadowContour: returned as is.
    - array-like: (M, 3) points; (K,) radii at equal angles from 0; (K, 2) columns
      (theta rad, radius m); a 2-D bool image, or with `pixel_size` any other (H, W) or
      (H, W, 3|4) image -> `ShadowContour.from_image(obj, pixel_size, center)`.
    - trimesh.Trimesh / PointCloud / Scene: the vertices.
    - a path, by extension: .ply .obj .stl .off .glb (via trimesh); .xyz .txt .csv .pts
      (numeric text split by commas/semicolons/whitespace, header lines skipped: 3 or more
      columns -> points from the first 3, 2 -> theta/radius, 1 -> radii); .h5 .hdf5
      (dataset 'points', else 'positions' of a clothjax drape file, else 'radius' with
      optional 'theta', else image 'shadow'/'image' with a 'pixel_size' attribute or
      dataset); .png .jpg .jpeg .bmp .tif .tiff (a shadow photograph, needs `pixel_size`).
    Raises FileNotFoundError for a missing file, ValueError for anything unreadable.
    """
    if isinstance(obj, (PointCloud, ShadowContour)):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return load_file(Path(obj), pixel_size, center)
    vertices = trimesh_vertices(obj)
    if vertices is not None:
        return PointCloud(vertices)
    return from_array(np.asarray(obj), pixel_size, center)


def from_array(a: np.ndarray, pixel_size, center) -> PointCloud | ShadowContour:
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"cannot make a target from an array of {a.dtype}")
    if a.ndim == 1:
        return ShadowContour.from_radii(a)
    is_image = (a.ndim == 2 and a.dtype == bool) or (a.ndim == 3 and a.shape[2] in (3, 4))
    if not is_image and a.ndim == 2:
        if a.shape[1] == 3:
            return PointCloud(a)
        if a.shape[1] == 2:
            return ShadowContour(theta=a[:, 0], radius=a[:, 1])
        is_image = pixel_size is not None
    if is_image:
        if pixel_size is None:
            raise ValueError(NEEDS_PIXEL_SIZE)
        return ShadowContour.from_image(a, pixel_size, center)
    raise ValueError(f"cannot tell what kind of target an array of shape {a.shape} is: expected (M, 3) points, "
                     "(K,) radii, (K, 2) theta/radius or a shadow image with its pixel_size")


def trimesh_vertices(obj) -> np.ndarray | None:
    """The vertices (m) of a trimesh mesh, point cloud or scene; None for anything else."""
    import trimesh

    if isinstance(obj, trimesh.Scene):
        # dump() applies each node's transform, so the parts land where the scan put them.
        parts = [g.vertices for g in obj.dump() if hasattr(g, "vertices")]
        return np.concatenate(parts) if parts else np.empty((0, 3))
    if isinstance(obj, (trimesh.Trimesh, trimesh.PointCloud)):
        return np.asarray(obj.vertices)
    return None


def load_file(path: Path, pixel_size, center) -> PointCloud | ShadowContour:
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"unknown target format {suffix!r} for {path}: use one of {', '.join(FORMATS)}")
    if suffix in IMAGE_FORMATS and pixel_size is None:
        raise ValueError(NEEDS_PIXEL_SIZE)
    try:
        if suffix in MESH_FORMATS:
            raw = read_mesh(path, suffix)
        elif suffix in TEXT_FORMATS:
            raw = read_table(path)
        elif suffix in HDF5_FORMATS:
            raw = read_hdf5(path)
        else:
            import matplotlib.image

            raw = {"image": matplotlib.image.imread(path)}
    except NoTarget as e:
        raise ValueError(f"{e}") from None
    except Exception as e:  # noqa: BLE001 - parsers fail in many ways; the user needs one line
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"cannot read target {path}: {reason}") from None
    try:
        if "image" in raw:
            size = pixel_size if pixel_size is not None else raw.get("pixel_size")
            if size is None:
                raise ValueError(NEEDS_PIXEL_SIZE)
            return ShadowContour.from_image(raw["image"], float(size), center)
        return from_array(raw["array"], pixel_size, center)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


class NoTarget(Exception):
    """A readable file that holds no recognisable target (its message is user-facing)."""


def read_mesh(path: Path, suffix: str) -> dict:
    import trimesh

    vertices = trimesh_vertices(trimesh.load(path, process=False))
    if suffix == ".stl":
        # STL stores every triangle's corners separately: without merging, each surface
        # point would count about six times in a point-to-surface loss.
        vertices = np.unique(vertices, axis=0)
    return {"array": np.asarray(vertices, dtype=np.float64).reshape(-1, 3)}


def read_table(path: Path) -> dict:
    """Numeric columns; leading non-numeric lines (headers) and a lone point count are skipped."""
    lines = [ln.split("#", 1)[0].strip() for ln in path.read_text(errors="strict").splitlines()]
    lines = [ln.replace(",", " ").replace(";", " ") for ln in lines if ln]
    start = 0
    while start < len(lines) and not is_numeric(lines[start]):
        start += 1
    if start + 1 < len(lines) and len(lines[start].split()) == 1 and len(lines[start + 1].split()) > 1:
        start += 1  # .pts files begin with the number of points
    if start == len(lines):
        raise NoTarget(f"{path} holds no numeric rows")
    table = np.loadtxt(lines[start:], dtype=np.float64, ndmin=2)
    return {"array": table[:, :3] if table.shape[1] > 3 else (table[:, 0] if table.shape[1] == 1 else table)}


def is_numeric(line: str) -> bool:
    try:
        [float(t) for t in line.split()]
    except ValueError:
        return False
    return True


def read_hdf5(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        def dataset(name):
            d = f.get(name)
            return d[...] if isinstance(d, h5py.Dataset) else None

        for name in ("points", "positions"):
            if (a := dataset(name)) is not None:
                return {"array": np.asarray(a, dtype=np.float64)}
        if (r := dataset("radius")) is not None:
            r, t = np.asarray(r, dtype=np.float64).ravel(), dataset("theta")
            return {"array": r if t is None else np.column_stack([np.ravel(t), r])}
        for name in ("shadow", "image"):
            if (img := dataset(name)) is not None:
                size = f[name].attrs.get("pixel_size", f.attrs.get("pixel_size", dataset("pixel_size")))
                return {"image": img, "pixel_size": None if size is None else float(np.ravel(size)[0])}
        found = []
        f.visititems(lambda name, item: found.append(name) if isinstance(item, h5py.Dataset) else None)
    raise NoTarget(f"no target in {path}: expected a dataset 'points', 'positions', 'radius' or "
                   f"'shadow'/'image'; found {', '.join(found) or 'no datasets'}")


def check_units(target: PointCloud | ShadowContour, scale: float, what: str = "the scene") -> None:
    """Catch targets in the wrong units.

    scale: the scene's characteristic size, m (0.15 for a 15 cm strip; the specimen radius
    for Cusick). A point cloud's extent (largest max - min over the axes) or a contour's
    largest radius must lie within [scale / 50, 20 * scale], else ValueError.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive length in m, got {scale!r}")
    if isinstance(target, PointCloud):
        size, noun = float(np.max(np.ptp(target.points, axis=0))), "target spans"
    elif isinstance(target, ShadowContour):
        size, noun = float(np.max(target.radius)), "target shadow radius reaches"
    else:
        raise TypeError(f"expected a PointCloud or ShadowContour, got {type(target).__name__}")
    if scale / 50 <= size <= 20 * scale:
        return
    ratio = size / scale
    # Judge the unit on a log scale: a drape is rarely exactly `scale` across.
    if 10**2.5 <= ratio < 10**3.5:
        hint = "is it in millimetres? "
    elif 20 <= ratio < 10**2.5:
        hint = "is it in centimetres? "
    else:
        hint = ""
    raise ValueError(f"{noun} {size:.3g} m but {what} is {scale:.3g} m across: {hint}clothjax expects metres")
