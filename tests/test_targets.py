import os

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

from fitting.targets import PointCloud, ShadowContour, check_units, load_target  # noqa: E402

PX = 1e-3  # m per pixel of the synthetic shadow
CX, CY = 261.3, 237.6  # its centre, pixels (col, row): deliberately off the pixel grid


def lobed(theta):
    """The synthetic drape outline, m: a 0.2 m disc with 8 sinusoidal lobes."""
    return 0.2 + 0.02 * np.cos(8 * theta)


@pytest.fixture(scope="module")
def shadow_mask():
    rows, cols = np.mgrid[:480, :520]
    x, y = (cols - CX) * PX, (CY - rows) * PX
    return np.hypot(x, y) < lobed(np.arctan2(y, x))


@pytest.fixture
def cloud():
    return np.random.default_rng(0).uniform(-0.1, 0.1, size=(50, 3))


def assert_same_points(a, b):
    """Point sets equal up to order (files may reorder or deduplicate)."""
    np.testing.assert_allclose(np.unique(a, axis=0), np.unique(b, axis=0), atol=1e-6)


def assert_recovers_lobes(contour, tol_px=1.5):
    err = contour.resample(360) - lobed(2 * np.pi * np.arange(360) / 360)
    assert np.max(np.abs(err)) < tol_px * PX


# ------------------------------------------------------------------------ PointCloud
def test_point_cloud_is_float64_and_read_only(cloud):
    pc = PointCloud(cloud.astype(np.float32))
    assert pc.points.dtype == np.float64 and pc.points.shape == (50, 3)
    with pytest.raises(ValueError):
        pc.points[0, 0] = 1.0


@pytest.mark.parametrize("points, phrase", [
    (np.zeros((0, 3)), "empty"),
    ([], "empty"),
    (np.zeros((5, 2)), "(M, 3) array, got shape (5, 2)"),
    (np.zeros((2, 3)), "at least 3 points"),
])
def test_point_cloud_rejects_bad_shapes(points, phrase):
    with pytest.raises(ValueError, match="target") as e:
        PointCloud(points)
    assert phrase in str(e.value)


def test_point_cloud_counts_nans(cloud):
    cloud[:4, 0] = np.nan
    cloud[7, 2] = np.inf
    with pytest.raises(ValueError, match="contain 5 NaN/inf values"):
        PointCloud(cloud)


# ---------------------------------------------------------------------- ShadowContour
def test_contour_from_radii_round_trips():
    r = lobed(2 * np.pi * np.arange(72) / 72)
    c = ShadowContour.from_radii(r)
    np.testing.assert_allclose(c.resample(72), r)
    np.testing.assert_allclose(c.resample(720)[::10], r)


def test_contour_sorts_wraps_and_interpolates_periodically():
    theta = np.linspace(-np.pi, np.pi, 64)  # includes both -π and π: the same angle twice
    c = ShadowContour(theta=theta[::-1], radius=lobed(theta[::-1]))
    assert np.all(np.diff(c.theta) > 0) and c.theta[0] >= 0 and c.theta[-1] < 2 * np.pi
    assert c.theta.size == 63
    np.testing.assert_allclose(c.resample(360), lobed(2 * np.pi * np.arange(360) / 360), atol=2e-3)
    # Between the last stored angle and 2π the interpolation wraps to the first one.
    two = ShadowContour(theta=np.arange(8) * np.pi / 4, radius=np.arange(1.0, 9.0))
    assert two.resample(16)[15] == pytest.approx(4.5)


@pytest.mark.parametrize("theta, radius, phrase", [
    (np.arange(5.0), np.ones(5), "at least 8"),
    (np.arange(10.0), np.ones(9), "same length"),
    (np.arange(10.0), np.r_[np.ones(9), np.nan], "NaN/inf"),
    (np.arange(10.0), np.r_[np.ones(9), -1.0], "positive"),
])
def test_contour_rejects_bad_input(theta, radius, phrase):
    with pytest.raises(ValueError, match=phrase):
        ShadowContour(theta=theta, radius=radius)


def test_contour_from_bool_image(shadow_mask):
    assert_recovers_lobes(ShadowContour.from_image(shadow_mask, PX, center=(CX, CY)))
    assert_recovers_lobes(ShadowContour.from_image(shadow_mask, PX))  # centroid as the centre


def test_contour_from_grey_image_is_dark_class(shadow_mask):
    grey = np.where(shadow_mask, 40, 220).astype(np.uint8)  # dark shadow on a light ground
    assert_recovers_lobes(ShadowContour.from_image(grey, PX, center=(CX, CY)))


def test_contour_from_png(shadow_mask, tmp_path):
    path = tmp_path / "shadow.png"
    plt.imsave(path, ~shadow_mask, cmap="gray")  # black shadow on white
    assert_recovers_lobes(load_target(path, pixel_size=PX))
    assert_recovers_lobes(load_target(str(path), pixel_size=PX, center=(CX, CY)))


@pytest.mark.parametrize("pixel_size", [0.0, -1e-3, float("nan")])
def test_image_rejects_bad_pixel_size(shadow_mask, pixel_size):
    with pytest.raises(ValueError, match="pixel size"):
        ShadowContour.from_image(shadow_mask, pixel_size)


def test_image_without_shadow_or_contrast():
    with pytest.raises(ValueError, match="no shadow"):
        ShadowContour.from_image(np.zeros((20, 20), bool), PX)
    with pytest.raises(ValueError, match="no contrast"):
        ShadowContour.from_image(np.full((20, 20), 0.5), PX)


# ------------------------------------------------------------------------ load_target
def test_load_passes_targets_through(cloud):
    pc = PointCloud(cloud)
    assert load_target(pc) is pc


def test_load_arrays(cloud, shadow_mask):
    assert isinstance(load_target(cloud), PointCloud)
    assert isinstance(load_target(cloud.tolist()), PointCloud)
    r = lobed(np.linspace(0, 2 * np.pi, 36, endpoint=False))
    np.testing.assert_allclose(load_target(r).resample(36), r)
    theta = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    np.testing.assert_allclose(load_target(np.column_stack([theta, r])).radius, r)
    assert_recovers_lobes(load_target(shadow_mask, pixel_size=PX, center=(CX, CY)))
    rgb = np.repeat(np.where(shadow_mask, 0.0, 1.0)[..., None], 3, axis=2)
    assert_recovers_lobes(load_target(rgb, pixel_size=PX, center=(CX, CY)))


def test_load_image_array_needs_pixel_size(shadow_mask):
    with pytest.raises(ValueError, match="needs its pixel size"):
        load_target(shadow_mask)


def test_load_trimesh_objects(cloud):
    assert_same_points(load_target(trimesh.PointCloud(cloud)).points, cloud)
    mesh = trimesh.creation.icosphere(1, radius=0.1)
    assert_same_points(load_target(mesh).points, mesh.vertices)


@pytest.mark.parametrize("ext", ["ply", "obj"])
def test_point_files_round_trip(cloud, tmp_path, ext):
    path = tmp_path / f"scan.{ext}"
    trimesh.PointCloud(cloud).export(path)
    assert_same_points(load_target(path).points, cloud)


@pytest.mark.parametrize("ext", ["ply", "obj", "stl", "off", "glb"])
def test_mesh_files_round_trip(tmp_path, ext):
    mesh = trimesh.creation.icosphere(1, radius=0.1)
    path = tmp_path / f"scan.{ext.upper()}"  # extensions are case-insensitive
    mesh.export(path, file_type=ext)
    assert_same_points(load_target(path).points, mesh.vertices)


def test_text_files_round_trip(cloud, tmp_path):
    np.savetxt(tmp_path / "scan.xyz", cloud)
    assert_same_points(load_target(tmp_path / "scan.xyz").points, cloud)
    with_normals = np.hstack([cloud, np.ones_like(cloud)])
    np.savetxt(tmp_path / "scan.csv", with_normals, delimiter=",", header="x,y,z,nx,ny,nz", comments="")
    np.testing.assert_allclose(load_target(tmp_path / "scan.csv").points, cloud)
    rows = "\n".join(" ".join(repr(float(v)) for v in p) for p in cloud)
    (tmp_path / "scan.pts").write_text(f"{len(cloud)}\n{rows}\n")  # .pts: a point count first
    np.testing.assert_allclose(load_target(tmp_path / "scan.pts").points, cloud)


def test_text_contours(tmp_path):
    theta = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    np.savetxt(tmp_path / "c.txt", np.column_stack([theta, lobed(theta)]), header="theta_rad radius_m")
    np.testing.assert_allclose(load_target(tmp_path / "c.txt").radius, lobed(theta))
    np.savetxt(tmp_path / "r.csv", lobed(theta))
    np.testing.assert_allclose(load_target(tmp_path / "r.csv").resample(90), lobed(theta))


def test_hdf5_files(cloud, tmp_path, shadow_mask):
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["points"] = cloud
    np.testing.assert_allclose(load_target(tmp_path / "p.h5").points, cloud)
    theta = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    with h5py.File(tmp_path / "c.hdf5", "w") as f:
        f["radius"], f["theta"] = lobed(theta), theta
    np.testing.assert_allclose(load_target(tmp_path / "c.hdf5").radius, lobed(theta))
    with h5py.File(tmp_path / "s.h5", "w") as f:
        f["shadow"] = shadow_mask
        f["shadow"].attrs["pixel_size"] = PX
    assert_recovers_lobes(load_target(tmp_path / "s.h5", center=(CX, CY)))


def test_hdf5_clothjax_drape(tmp_path):
    import clothjax as cj
    from clothjax import lab

    d = lab.cantilever(cj.named_fabrics()["cotton"], length=0.05)
    d.save(tmp_path / "d.h5")
    np.testing.assert_allclose(load_target(tmp_path / "d.h5").points, np.asarray(d.positions))


def test_hdf5_without_target_lists_datasets(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as f:
        f["temperature"] = np.ones(3)
        f["group/humidity"] = np.ones(3)
    with pytest.raises(ValueError, match="found temperature, group/humidity|found group/humidity, temperature"):
        load_target(tmp_path / "x.h5")


# ---------------------------------------------------------------------------- errors
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_target(tmp_path / "nope.ply")


def test_unknown_extension(tmp_path):
    (tmp_path / "scan.foo").write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"unknown target format '\.foo'.*use one of"):
        load_target(tmp_path / "scan.foo")


def test_image_file_needs_pixel_size(tmp_path, shadow_mask):
    plt.imsave(tmp_path / "s.png", ~shadow_mask, cmap="gray")
    with pytest.raises(ValueError, match=r"needs its pixel size \(m per pixel\)"):
        load_target(tmp_path / "s.png")


@pytest.mark.parametrize("ext", ["ply", "h5", "obj", "png", "csv"])
def test_corrupt_files(tmp_path, ext):
    path = tmp_path / f"junk.{ext}"
    path.write_bytes(os.urandom(2000))
    with pytest.raises(ValueError, match="cannot read target") as e:
        load_target(path, pixel_size=PX)
    assert "\n" not in str(e.value) and e.value.__cause__ is None


def test_bad_values_in_files_name_the_file(tmp_path, cloud):
    cloud[3] = np.nan
    np.savetxt(tmp_path / "scan.xyz", cloud)
    with pytest.raises(ValueError, match="scan.xyz: target points contain 3 NaN/inf"):
        load_target(tmp_path / "scan.xyz")
    (tmp_path / "empty.xyz").write_text("x y z\n")
    with pytest.raises(ValueError, match="no numeric rows"):
        load_target(tmp_path / "empty.xyz")


# ------------------------------------------------------------------------ check_units
def test_check_units_accepts_metres(cloud):
    check_units(PointCloud(cloud), 0.15)
    check_units(ShadowContour.from_radii(np.full(36, 0.2)), 0.15)


def test_check_units_spots_millimetres_and_centimetres(cloud):
    with pytest.raises(ValueError, match="millimetres") as e:
        check_units(PointCloud(cloud * 1000), 0.15)
    assert "clothjax expects metres" in str(e.value)
    with pytest.raises(ValueError, match="centimetres"):
        check_units(PointCloud(cloud * 100), 0.15, what="the strip")
    with pytest.raises(ValueError, match="shadow radius.*millimetres"):
        check_units(ShadowContour.from_radii(np.full(36, 200.0)), 0.15)


def test_check_units_too_small(cloud):
    with pytest.raises(ValueError, match="but the scene is 0.15 m across") as e:
        check_units(PointCloud(cloud * 1e-3), 0.15)
    assert "millimetres" not in str(e.value)
