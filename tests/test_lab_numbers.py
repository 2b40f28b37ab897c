"""The numbers labs report as fit targets: bending lengths, KES-F readings, the drape coefficient."""

import math

import numpy as np
import pytest

import clothjax as cj
import fitting
from clothjax import lab
from clothjax.cli import main
from clothjax.fabric import KES_B, KES_G
from fitting.terms import make_terms


def elastica_chord(gamma):
    nodes = np.asarray(lab.heavy_elastica(gamma, n=400))
    return math.degrees(math.atan2(nodes[-1, 1], nodes[-1, 0]))


def peirce_gamma():
    """Γ at which the heavy elastica's chord is at the test's 41.5° (bisection)."""
    lo, hi = 7.0, 9.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if elastica_chord(mid) < lab.PEIRCE_ANGLE else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("make, match", [
    (lambda: fitting.BendingLength(), "warp or a weft"),
    (lambda: fitting.BendingLength(-0.02), r"bending length \(warp\) must be positive"),
    (lambda: fitting.BendingLength(0.02, float("nan")), r"bending length \(weft\)"),
    (lambda: fitting.BendingLength(2.0), "give it in metres"),
    (lambda: fitting.BendingLength(0.02, sd=0), "sd"),
    (lambda: fitting.BendingLength.of((0.02, 0.01, 0.03)), "warp, weft"),
    (lambda: fitting.DrapeCoefficient(1.0), "between 0 and 1"),
    (lambda: fitting.DrapeCoefficient(-0.1), "between 0 and 1"),
    (lambda: fitting.DrapeCoefficient("high"), "drape coefficient"),
    (lambda: fitting.DrapeCoefficient(0.6, nodes=2), "at least 3"),
    (lambda: fitting.DrapeCoefficient(0.6, nodes=6.5), "whole number"),
    (lambda: fitting.KES(), "B or G"),
    (lambda: fitting.KES(B=0.0), "KES B must be positive"),
    (lambda: fitting.KES(G=float("inf")), "KES G"),
])
def test_bad_lab_numbers_name_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_lab_numbers_go_with_their_own_scene(cotton):
    with pytest.raises(ValueError, match="measured by the cusick scene"):
        make_terms("cantilever", fitting.DrapeCoefficient(0.6), {}, cotton, 5e-4)
    with pytest.raises(ValueError, match="longer than the 0.2 m strip"):
        make_terms("cantilever", fitting.BendingLength(0.12), {}, cotton, 5e-4)
    with pytest.raises(ValueError, match="overhang"):
        make_terms("cantilever", fitting.BendingLength(0.02), {"length": 0.1}, cotton, 5e-4)
    with pytest.raises(ValueError, match="KES"):
        make_terms("kes", np.zeros((10, 3)), {}, cotton, 5e-4)
    assert len(make_terms("cantilever", fitting.BendingLength(0.02, 0.017), {}, cotton, 5e-4)) == 2


def test_the_standard_bending_length_is_the_tests_reading(cotton):
    # a strip of the fabric at other overhangs: the test would read half the overhang at
    # which the exact elastica reaches 41.5°, c = (Γ₄₁.₅ B / ρg)^⅓ / 2
    gamma_p = peirce_gamma()
    assert gamma_p == pytest.approx(8.0, rel=0.002)
    density, bend = float(cotton.density), float(cotton.bend[0])
    reading = (gamma_p * bend / (density * cj.GRAVITY)) ** (1 / 3) / 2
    for overhang in (1.9 * reading, 2 * reading, 2.1 * reading):
        drape = lab.cantilever(cotton, length=overhang)
        assert float(lab.standard_bending_length(drape)) == pytest.approx(reading, rel=2e-3)
    # Peirce's formula is an approximation: it reads 1.8 % long at the test's angle
    assert float(lab.bending_length(lab.cantilever(cotton, length=2 * reading))) / reading == pytest.approx(
        1.018, abs=0.003)


def test_bend_from_bending_lengths(cotton):
    gamma_p = peirce_gamma()
    density, bend = float(cotton.density), np.asarray(cotton.bend)
    c = (gamma_p * bend / (density * cj.GRAVITY)) ** (1 / 3) / 2  # what the test reads on this fabric
    result = fitting.fit_joint([("cantilever", fitting.BendingLength(*c), {})], fabric=cotton.replace(bend=bend * 2),
                               free=("bend_warp", "bend_weft"))
    assert result.converged, result.message
    fitted = np.array([result.values["bend_warp"], result.values["bend_weft"]])
    np.testing.assert_allclose(fitted, bend, rtol=0.01)
    # c to ±0.5 mm of 2 cm gives B (∝ c³) to about 7.5 %
    sd = np.array([result.stderr["bend_warp"], result.stderr["bend_weft"]]) / fitted
    np.testing.assert_allclose(sd, 3 * 5e-4 / c, rtol=0.2)
    assert "bending length" in result.summary()


def test_kes_readings_fix_bend_and_shear(cotton):
    B, G = np.asarray(cotton.bend) / KES_B, float(cotton.shear) / KES_G
    start = cotton.replace(bend=cotton.bend * 3, shear=cotton.shear / 2)
    result = fitting.fit_joint([("kes", fitting.KES(B=tuple(B), G=G, relative_sd=0.05), {})], fabric=start,
                               free=("bend_warp", "bend_weft", "shear"))
    assert result.converged, result.message
    np.testing.assert_allclose([result.values["bend_warp"], result.values["bend_weft"]], cotton.bend, rtol=1e-3)
    assert result.values["shear"] == pytest.approx(float(cotton.shear), rel=1e-3)
    assert result.stderr["shear"] == pytest.approx(0.05 * float(cotton.shear), rel=0.05)


def test_fit_lab_numbers_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "kes.h5"
    assert main(["fit", "kes", "--kes-b", "0.16,0.1", "--kes-g", "0.9", "--free", "bend_warp,bend_weft,shear",
                 "--out", str(out)]) == 0
    assert out.exists() and out.with_suffix(".png").exists()
    assert "KES" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["fit", "cusick", "--dc", "1.2"], "between 0 and 1"),
    (["fit", "cusick", "--dc", "0.6", "--nodes", "2"], "at least 3"),
    (["fit", "cusick", "--nodes", "6"], "--nodes needs the --dc"),
    (["fit", "cantilever", "--bending-length", "-0.02"], "must be positive"),
    (["fit", "cantilever", "--bending-length", "0.15"], "longer than the 0.2 m strip"),
    (["fit", "cantilever", "--dc", "0.6"], "for the cusick scene"),
    (["fit", "cusick", "--bending-length", "0.02"], "for the cantilever scene"),
    (["fit", "kes", "--kes-b", "nan"], "KES B"),
    (["fit", "kes"], "give --kes-b"),
])
def test_bad_lab_numbers_on_the_command_line(argv, match, tmp_path, capsys):
    out = tmp_path / "fit.h5"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_bend_from_a_drape_coefficient(cotton):
    # the drape meter's numbers of another repeat of the test (other folds), coarse mesh
    drape = lab.cusick(cotton, resolution=0.012, seed=5)
    dc, nodes = float(lab.drape_coefficient(drape)), lab.node_count(drape)
    target = fitting.DrapeCoefficient(round(dc, 2), nodes, sd=0.01)
    result = fitting.fit_joint([("cusick", target, {"resolution": 0.012})], fabric=cotton.replace(bend=cotton.bend * 2),
                               free=("bend",), fold_repeats=2)
    assert result.converged, result.message
    fitted, sd = result.values["bend"][0], result.stderr["bend"][0]
    assert abs(fitted - cotton.bend[0]) < 2.5 * sd
    # one number with ±0.01 and the fold patterns' own spread: B to tens of per cent
    assert 0.03 < sd / fitted < 0.6
    assert result.terms[0].kind == "dc" and result.terms[0].noise >= 0.01
    assert "drape coefficient" in result.summary()
