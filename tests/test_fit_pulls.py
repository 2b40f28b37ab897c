"""Fitting the membrane to the tensile and bias-extension tests: targets, terms, CLI."""

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import fitting
from clothjax import lab
from clothjax.cli import main
from fitting.targets import ForceExtension, ShearAngles, read_readings
from fitting.terms import FORCE_NOISE, make_term

EXTENSIONS = np.array([0.002, 0.004, 0.006])


@pytest.fixture(scope="module")
def warp_record(cotton):
    """A warp tensile record of the cotton with 0.5 % noise."""
    drape = lab.tensile(cotton, direction="warp", extension=EXTENSIONS)
    rng = np.random.default_rng(3)
    return ForceExtension(EXTENSIONS, np.asarray(drape.force) * (1 + FORCE_NOISE * rng.normal(size=3)))


def test_stretch_is_recovered_from_a_tensile_record(cotton, warp_record):
    start = cotton.replace(stretch=cotton.stretch * jnp.array([2.5, 1.0]))
    result = fitting.fit("tensile", warp_record, fabric=start, free=("stretch_warp",), direction="warp")
    assert result.converged, result.message
    value, sd = float(result.values["stretch_warp"]), float(result.stderr["stretch_warp"])
    truth = float(cotton.stretch[0])
    assert abs(value - truth) < 2 * sd + 1e-9 and abs(value / truth - 1) < 0.01
    # three readings at 0.5 %: the slope to a few tenths of a percent (the standard error
    # follows the readings' actual scatter, which three readings estimate only roughly)
    assert 0.001 < sd / truth < 0.012
    assert result.terms[0].unit == "N" and result.rms[0] < 0.05
    assert "force at 3 extensions" in result.summary()


def test_pull_fit_report_and_file(cotton, warp_record, tmp_path):
    result = fitting.fit("tensile", warp_record, fabric=cotton, free=("stretch_warp",), direction="warp", maxiter=3)
    result.report(tmp_path / "fit.png")
    result.save(tmp_path / "fit.h5")
    with h5py.File(tmp_path / "fit.h5") as f:
        assert f["terms/0"].attrs["unit"] == "N" and f["terms/0/noise"].shape == (3,)
        np.testing.assert_allclose(f["terms/0/target"][...], warp_record.force)
    assert (tmp_path / "fit.png").stat().st_size > 10_000


@pytest.mark.parametrize("make, match", [
    (lambda: ForceExtension([0.001, np.nan], [1.0, 2.0]), "NaN or infinite"),
    (lambda: ForceExtension([0.001, 0.002], [1.0]), "1-D of one length"),
    (lambda: ForceExtension([-0.001, 0.002], [1.0, 2.0]), "extensions must be positive"),
    (lambda: ForceExtension([0.002, 0.002], [1.0, 2.0]), "listed twice"),
    (lambda: ForceExtension(["a"], [1.0]), "must be numbers"),
    (lambda: ShearAngles([0.01], [120.0]), "between -90 and 90"),
])
def test_bad_readings_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_readings_are_sorted_and_read_from_files(tmp_path):
    record = ForceExtension([0.004, 0.002], [2.0, 1.0])
    np.testing.assert_allclose(record.extension, [0.002, 0.004])
    np.testing.assert_allclose(record.force, [1.0, 2.0])
    (tmp_path / "f.csv").write_text("extension_m,force_N\n0.002,1.0\n0.004,2.0\n")
    np.testing.assert_allclose(read_readings(tmp_path / "f.csv").force, [1.0, 2.0])
    with h5py.File(tmp_path / "a.h5", "w") as f:
        f["extension"], f["shear_angle"] = [0.01, 0.02], [5.0, 10.0]
    np.testing.assert_allclose(read_readings(tmp_path / "a.h5", "angle").angle, [5.0, 10.0])
    (tmp_path / "bad.csv").write_text("0.002,1.0,3\n")
    with pytest.raises(ValueError, match="two columns"):
        read_readings(tmp_path / "bad.csv")
    with pytest.raises(FileNotFoundError):
        read_readings(tmp_path / "missing.csv")


@pytest.mark.parametrize("scene, target, kwargs, match", [
    ("tensile", ForceExtension([0.25], [1.0]), {}, "not smaller than the 0.2 m specimen"),
    ("tensile", ShearAngles([0.01], [5.0]), {}, "bias-extension measurement"),
    ("tensile", ForceExtension([0.002], [1.0]), {"extension": 0.002}, "do not pass extension"),
    ("tensile", ForceExtension([0.002], [1.0]), {"noise": 0.01, "relative_noise": 0.01}, "not both"),
    ("tensile", ForceExtension([0.002], [1.0]), {"relative_noise": -1}, "positive fraction"),
    ("tensile", np.zeros((10, 3)) + np.arange(10)[:, None] * 0.01, {}, "needs the one extension"),
    ("bias", ForceExtension([0.002], [1.0]), {"length": 0.15, "width": 0.10}, "at least twice as long"),
    ("cantilever", ForceExtension([0.002], [1.0]), {}, "tensile or bias-extension measurement"),
])
def test_bad_pull_terms_are_refused(cotton, scene, target, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_term(scene, target, kwargs, cotton, 5e-4)


def test_cli_fits_a_tensile_record(tmp_path, capsys, warp_record):
    table = tmp_path / "warp.csv"
    np.savetxt(table, np.column_stack([warp_record.extension, warp_record.force]), delimiter=",",
               header="extension_m,force_N")
    out = tmp_path / "fit.h5"
    code = main(["fit", "tensile", "--force-extension", str(table), "--direction", "warp", "--free", "stretch_warp",
                 "--out", str(out), "--stretch", "1.2e4,3000"])
    assert code == 0, capsys.readouterr().err
    assert "stretch_warp" in capsys.readouterr().out and out.exists() and out.with_suffix(".png").exists()


@pytest.mark.parametrize("argv, match", [
    (["fit", "tensile", "--free", "stretch"], "nothing to fit"),
    (["fit", "cantilever", "--force-extension", "x.csv"], "for the tensile and bias tests"),
    (["fit", "tensile", "--shear-angles", "x.csv"], "bias-extension measurement"),
    (["fit", "bias", "--target", "scan.ply"], "needs the --extension"),
    (["fit", "tensile", "--force-extension", "x.csv", "--force-noise", "-1"], "--force-noise must be a positive number"),
    (["fit", "tensile", "--force-extension", "missing.csv"], "no such file"),
    (["drape", "bias", "--width", "0.2"], "at least twice as long"),
    (["drape", "tensile", "--extension", "0.5"], "--extension must be positive and smaller"),
])
def test_cli_refuses_bad_pull_input(tmp_path, capsys, argv, match):
    code = main([*argv, "--out", str(tmp_path / ("f.h5" if argv[0] == "fit" else "d.png"))])
    assert code == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_drapes_a_bias_specimen(tmp_path, capsys):
    out = tmp_path / "bias.png"
    assert main(["drape", "bias", "--extension", "0.02", "--resolution", "0.01", "--out", str(out)]) == 0
    assert "central shear angle" in capsys.readouterr().out and out.stat().st_size > 10_000
