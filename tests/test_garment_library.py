"""The shipped garments: their drafts, their pattern files, and sewing one from the command line."""

import json
import math

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

import clothjax as cj
from clothjax import garment as G
from clothjax.cli import main
from clothjax.garment import library


def _same_json(a, b, where="") -> str | None:
    """Where two JSON trees differ ('' if nowhere), numbers compared to 10⁻¹² relative: the
    drafts' trigonometry differs in the last bit between NumPy releases (seen: 2.4.6)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return f"{where}: keys {sorted(set(a) ^ set(b))}"
        return next((d for k in a if (d := _same_json(a[k], b[k], f"{where}/{k}"))), "")
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{where}: {len(a)} items against {len(b)}"
        return next((d for i, (u, v) in enumerate(zip(a, b)) if (d := _same_json(u, v, f"{where}[{i}]"))), "")
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        return "" if math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12) else f"{where}: {a} against {b}"
    return "" if a == b else f"{where}: {a!r} against {b!r}"


def test_shipped_files_are_the_drafts(tmp_path):
    """The package's pattern files are what the drafts write at the default measurements."""
    written = library.write_shipped(tmp_path)
    assert [p.name for p in written] == [f"{n}_specification.json" for n in G.SHIPPED]
    for path in written:
        shipped = library.PATTERNS / path.name
        where = _same_json(json.loads(path.read_text()), json.loads(shipped.read_text()))
        assert not where, f"{shipped} is stale ({where}): regenerate it with clothjax.garment.library.write_shipped()"
    assert _same_json({"a": [1.0, 2.0]}, {"a": [1.0, 2.0 + 1e-9]}) == "/a[1]: 2.0 against 2.000000001"


@pytest.mark.parametrize("name,panels,darts", [("skirt", 2, 4), ("shirt", 6, 0), ("dress", 4, 10)])
def test_shipped_garments_read_as_patterns(name, panels, darts):
    pattern = G.shipped(name)
    assert (len(pattern.panels), len(pattern.darts)) == (panels, darts)
    draft = library.DRAFTS[name]()
    for key, panel in pattern.panels.items():  # the file holds the draft's panels, placed alike
        np.testing.assert_allclose(panel.rotation, draft.panels[key].rotation, atol=1e-12)
        np.testing.assert_allclose(panel.translation, draft.panels[key].translation, atol=1e-12)
        assert abs(panel.area - draft.panels[key].area) < 1e-9


def test_seams_join_matching_lengths_and_darts_shape_the_waist():
    skirt = G.shipped("skirt")
    for st in skirt.stitches:  # a draft's seams need no easing
        assert abs(skirt.side_length(st.a) - skirt.side_length(st.b)) < 1e-3 * skirt.side_length(st.a)
    front = skirt.panels["front"]
    waist = sum(e.chord for e in front.edges if e.label.startswith("waist"))
    # the front's finished waist (darts closed) is a quarter of the body's plus its ease, times two
    assert waist == pytest.approx((0.76 + 0.02) / 2, abs=1e-9)
    dress = G.shipped("dress")
    labels = {e.label for e in dress.panels["bodice_front"].edges}
    assert {"dart_bust_right_in", "dart_bust_left_out", "dart_right_in"} <= labels
    # the front side seam's two stretches, either side of the bust dart, cover the back's one
    sides = [st for st in dress.stitches if st.a.panel == "bodice_front" and "side" in
             dress.panels["bodice_front"].edges[st.a.edge].label]
    assert len(sides) == 4 and sorted((st.b.start, st.b.end) for st in sides)[0][0] == 0.0


def test_shirt_sleeves_straddle_the_arms():
    """Each sleeve half starts beside its arm, in front of or behind it, so the seams close
    around the arm (the mannequin's arm axis crosses every sleeve panel's outline)."""
    shirt = G.shipped("shirt")
    body = G.Mannequin.make()
    for name in ("right_sleeve_front", "right_sleeve_back", "left_sleeve_front", "left_sleeve_back"):
        panel = shirt.panels[name]
        outline = panel.place(panel.outline())
        side = 1 if name.startswith("right") else 0
        start, end = np.asarray(body.parts[2 + side, :3]), np.asarray(body.parts[2 + side, 3:6])
        t = np.linspace(0, 1, 400)[:, None]
        axis = start + t * (end - start)
        from matplotlib.path import Path as Polygon

        inside = Polygon(outline[:, [0, 2]]).contains_points(axis[:, [0, 2]])
        assert inside.any() and not inside.all()
        assert np.all(np.abs(outline[:, 1]) > 0.1)  # off the arm (its radius is ~5 cm)


@pytest.mark.parametrize("kwargs,match", [
    (dict(waist=-0.7), "waist must be a positive length"),
    (dict(flare=60.0), "flare must be 0–45 degrees"),
    (dict(length=float("nan")), "length must be a positive length"),
])
def test_bad_measurements_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        G.a_line_skirt(**kwargs)


def test_unknown_shipped_garment():
    with pytest.raises(ValueError, match="shipped garments are skirt, shirt, dress"):
        G.shipped("kilt")


@pytest.mark.parametrize("args,match", [
    (["garment", "kilt", "--out", "{d}"], "pattern must be one of skirt, shirt, dress"),
    (["garment", "skirt", "--out", "{d}/missing"], "does not exist"),
    (["garment", "skirt", "--out", "{d}", "--resolution", "0.5"], "--resolution must be"),
    (["garment", "{d}/nothing.json", "--out", "{d}"], "no such file"),
    (["garment", "{d}/bad.json", "--out", "{d}"], "not a readable JSON file"),
    (["garment", "skirt", "--out", "{d}", "--body", "{d}/open.obj"], "not closed"),
    (["garment", "skirt", "--out", "{d}", "--body", "{d}/closed.obj", "--body-units", "cm"], "tall: check its units"),
    (["garment", "skirt", "--out", "{d}", "--bend=-1"], "Fabric.bend must be positive"),
    (["garment", "skirt", "--out", "{d}", "--seam-tolerance", "0.02"], "--seam-tolerance must be a positive length"),
    (["garment", "skirt", "--out", "{d}", "--self-collision", "0"], "--self-collision must be a positive thickness"),
    (["garment", "skirt", "--out", "{d}", "--coarse", "-0.03"], "--coarse must be 0 (none) or"),
    (["garment", "skirt", "--out", "{d}", "--coarse", "nan"], "--coarse must be 0 (none) or"),
    (["garment", "skirt", "--out", "{d}", "--self-collision", "nan"], "--self-collision must be a positive thickness"),
    (["garment", "skirt", "--out", "{d}", "--friction", "-0.2"], "--friction must be a coefficient"),
    (["garment", "skirt", "--out", "{d}", "--friction", "nan"], "--friction must be a coefficient"),
    (["garment", "skirt", "--out", "{d}", "--mannequin", "knees=0.4"], "NAME one of height, bust"),
    (["garment", "skirt", "--out", "{d}", "--mannequin", "hips=wide"], "expected a number for hips"),
    (["garment", "skirt", "--out", "{d}", "--mannequin", "hips=99"], "girths are in metres"),
    (["garment", "skirt", "--out", "{d}", "--mannequin", "arm_pose_angle=120"], "arm_pose_angle must be 0–90"),
    (["garment", "skirt", "--out", "{d}", "--mannequin", "thigh=nan"], "thigh must be a positive length"),
    (["garment", "skirt", "--out", "{d}", "--body", "{d}/closed.obj", "--mannequin", "hips=1"], "cannot go with --body"),
    (["garment", "{d}/unplaced.json", "--out", "{d}"], "panel 'sleeve': cannot tell which arm it dresses"),
])
def test_garment_command_bad_input_one_line_exit_2(tmp_path, capsys, args, match):
    import trimesh

    (tmp_path / "bad.json").write_text("{ not json")
    # a panel without a placement whose name does not say which arm: it cannot be arranged
    edges = [{"endpoints": [0, 1]}, {"endpoints": [1, 2]}, {"endpoints": [2, 0]}]
    sleeve = {"vertices": [[0, 0], [30, 0], [0, 40]], "edges": edges}
    (tmp_path / "unplaced.json").write_text(json.dumps({"pattern": {"panels": {"sleeve": sleeve}, "stitches": []}}))
    sphere = trimesh.creation.icosphere(radius=0.8)
    sphere.export(tmp_path / "closed.obj")
    trimesh.Trimesh(sphere.vertices, sphere.faces[:-5]).export(tmp_path / "open.obj")
    before = set(tmp_path.iterdir())
    code = main([a.format(d=tmp_path) for a in args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert match in err and "\n" not in err and "Traceback" not in err
    assert set(tmp_path.iterdir()) == before


@pytest.mark.parametrize("args,match", [
    (["fit", "garment", "--target", "{d}/scan.csv", "--out", "{d}/f.h5"], "fit garment needs --pattern"),
    (["fit", "garment", "--pattern", "skirt", "--out", "{d}/f.h5"], "nothing to fit: give --target"),
    (["fit", "garment", "--pattern", "kilt", "--target", "{d}/scan.csv", "--out", "{d}/f.h5"],
     "pattern must be one of skirt, shirt, dress"),
    (["fit", "garment", "--pattern", "skirt", "--target", "{d}/scan.csv", "--out", "{d}/f.h5", "--resolution", "0.03"],
     "the scan {d}/scan.csv has 40 points; the skirt at 3 cm has 870 particles"),
    (["fit", "garment", "--pattern", "skirt", "--target", "{d}/radii.csv", "--out", "{d}/f.h5"],
     "not to a shadow contour"),
    (["fit", "garment", "--pattern", "skirt", "--target", "{d}/scan.csv", "--out", "{d}/f.h5", "--length", "0.1"],
     "--length is a lab specimen's"),
    (["fit", "garment", "--pattern", "skirt", "--target", "{d}/scan.csv", "--out", "{d}/f.h5", "--resolution", "0.5"],
     "--resolution must be"),
    (["fit", "cantilever", "--target", "{d}/scan.csv", "--out", "{d}/f.h5", "--pattern", "skirt"],
     "--pattern is for the garment scene, not cantilever"),
    (["fit", "cusick", "--dc", "0.6", "--out", "{d}/f.h5", "--resolution", "0.02"],
     "--resolution is for the garment scene, not cusick"),
])
def test_garment_fit_command_bad_input_one_line_exit_2(tmp_path, capsys, args, match):
    """`clothjax fit garment` refuses bad input in a second, before sewing anything."""
    np.savetxt(tmp_path / "scan.csv", np.random.default_rng(0).uniform(0.2, 1.0, (40, 3)), delimiter=",")
    np.savetxt(tmp_path / "radii.csv", np.full(90, 0.12))
    before = set(tmp_path.iterdir())
    code = main([a.format(d=tmp_path) for a in args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert match.format(d=tmp_path) in err and "\n" not in err and "Traceback" not in err
    assert set(tmp_path.iterdir()) == before


@pytest.mark.slow
def test_garment_fit_command_recovers_the_bend_of_a_sewn_skirt(tmp_path):
    """From the shell: the skirt sewn in cotton at 3 cm by `clothjax garment` is the scan
    (its positions, registered by construction); `clothjax fit garment` sews it again 3×
    too stiff and fits bend back within its standard error and 5 %."""
    import subprocess
    import sys

    truth = cj.named_fabrics()["cotton"]
    cli = [sys.executable, "-m", "clothjax.cli"]
    sewn = subprocess.run(cli + ["garment", "skirt", "--resolution", "0.03", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=900)
    assert sewn.returncode == 0, sewn.stderr[-2000:]
    start = ",".join(f"{3 * b:g}" for b in np.asarray(truth.bend))
    fit = subprocess.run(cli + ["fit", "garment", "--pattern", "skirt", "--resolution", "0.03", "--target",
                                str(tmp_path / "skirt.h5"), "--bend", start, "--out", str(tmp_path / "fit.h5")],
                         capture_output=True, text=True, timeout=1800)
    assert fit.returncode == 0, fit.stderr[-2000:]
    assert "sewing skirt" in fit.stderr and "bend" in fit.stdout and (tmp_path / "fit.png").exists()
    with h5py.File(tmp_path / "fit.h5") as f:
        fitted = float(f["values/bend"][0]) / float(truth.bend[0])
        sd = float(f["stderr/bend"][0]) / float(f["values/bend"][0])
    assert abs(fitted - 1) < 0.05 and abs(fitted - 1) < 3 * sd + 0.01


def test_garment_command_sews_the_skirt(tmp_path, capsys):
    """The shipped skirt, sewn onto the mannequin at 5 cm from the command line: the files
    hold what the README says, the seams are closed and nothing is inside the body."""
    assert main(["garment", "skirt", "--resolution", "0.05", "--out", str(tmp_path), "--fabric", "denim"]) == 0
    out = capsys.readouterr().out
    assert "skirt:" in out and "largest seam gap" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skirt.h5", "skirt.obj", "skirt.png"]
    with h5py.File(tmp_path / "skirt.h5") as f:
        x, faces, seams = f["positions"][...], f["faces"][...], f["seams"][...]
        assert x.shape == (f["uv"].shape[0], 3) and f["panel"].shape == (len(x),)
        assert set(np.unique(f["panel"][...])) == {0, 1}
        assert f["body_vertices"].shape[1] == 3 and f["body_faces"].shape[1] == 3
        assert f.attrs["fabric/density_kg_per_m2"] == cj.named_fabrics()["denim"].density
        assert f.attrs["solver/converged"]
        gap = np.linalg.norm(x[seams[:, 0]] - x[seams[:, 1]], axis=1).max()
        assert gap <= G.SEAM_TOLERANCE and math.isclose(gap, f.attrs["solver/largest_seam_gap_m"])
        body = G.Mannequin.make()
        import jax.numpy as jnp

        assert float(jnp.min(body.signed_distance(jnp.asarray(x)))) > -2e-3
        # the skirt hangs from the waist: its top at the mannequin's waist, the hem below the hips
        assert 1.0 < x[:, 2].max() < 1.12 and x[:, 2].min() < 0.6
    assert faces.max() < len(x)


@pytest.mark.parametrize("name", ["skirt", "shirt"])
def test_a_symmetric_pattern_meshed_symmetrically_sews_symmetric(name):
    """`sew(symmetric=True)`: skirt and shirt are symmetric left to right, like the mannequin,
    and so are their meshes (the shirt's sleeves meshed alike), so the garments sew
    symmetric (on Triangle's own meshes the 5 cm skirt hangs up to 3.5 cm askew)."""
    denim = cj.named_fabrics()["denim"]
    x = G.sew(G.shipped(name), denim, resolution=0.05, symmetric=True).positions
    assert cKDTree(x).query(x * [-1.0, 1.0, 1.0])[0].max() < 1e-6


def test_gradient_through_a_sewn_sleeve_matches_finite_differences():
    """A loose sleeve (a tube sewn from two panels) settled on a horizontal arm under
    gravity: d(mean height)/d(bend) by the implicit function theorem equals central
    differences taken from the base drape (the fold branch kept, `x0=`) within 2 %."""
    import jax
    import jax.numpy as jnp

    length, width = 0.12, 0.22  # along the arm, across it
    corners = [(0, 0), (length, 0), (length, width), (0, width)]
    edges = tuple(G.Line(corners[k], corners[(k + 1) % 4]) for k in range(4))
    panels = {side: G.Panel(edges, translation=(-length / 2, -width / 2, z)) for side, z in (("upper", 0.05),
                                                                                           ("lower", -0.05))}
    seams = tuple(G.Stitch(G.SeamSide("upper", e), G.SeamSide("lower", e), reverse=False) for e in (0, 2))
    mesh = G.mesh_pattern(G.Pattern(panels, seams, name="sleeve"), 0.02)
    arm = cj.Capsule((-0.2, 0.0, 0.0), (0.2, 0.0, 0.0), 0.04)
    scene = G.garment_scene(mesh, colliders=(arm,))
    fabric = cj.named_fabrics()["cotton"]
    base = cj.settle(scene, fabric, max_steps=1500, max_move=0.01)
    assert mesh.seam_gaps(base.positions).max() < 3e-3
    x0 = base.positions

    def height(bend, steps):
        return jnp.mean(cj.settle(scene, fabric.replace(bend=bend), x0, max_steps=steps).positions[:, 2])

    bend = jnp.asarray(fabric.bend)
    grad = jax.grad(lambda b: height(b, 0))(bend)
    h = 0.02 * bend
    for k in range(2):
        step = jnp.zeros(2).at[k].set(h[k])
        fd = (height(bend + step, 1500) - height(bend - step, 1500)) / (2 * h[k])
        assert float(grad[k]) == pytest.approx(float(fd), rel=0.02)
    assert float(jnp.abs(grad).min()) > 0  # both rigidities shape the sleeve


@pytest.mark.slow
@pytest.mark.parametrize("name", ["shirt", "dress"])
def test_shipped_garments_sew_onto_the_mannequin(name):
    """The shirt and the dress at 3 cm (about a minute each): they settle, nothing is NaN
    or inside the body, and the tightened seams are closed to `SEAM_TOLERANCE`."""
    sewn = G.sew(G.shipped(name), cj.named_fabrics()["cotton"], resolution=0.03)
    report = sewn.report()
    assert report["converged"] and np.all(np.isfinite(sewn.positions))
    assert report["inside_2mm_fraction"] < 1e-3
    assert report["largest_seam_gap_m"] <= G.SEAM_TOLERANCE


def test_a_sewn_garments_report_is_measured_once_and_handed_out_as_copies(monkeypatch):
    """`SewnGarment.report()` (written by `save`, printed by the command line) measures the
    body's distance and the layer crossings once: ~2 s at 1 cm each time before."""
    import importlib

    sewing = importlib.import_module("clothjax.garment.sew")  # the module (the package exports the function)
    mesh = G.mesh_pattern(G.shipped("skirt"), 0.05)
    collider, skin = sewing.body_and_mesh(None, spacing=0.03)
    sewn = G.SewnGarment("skirt", mesh, mesh.positions, cj.named_fabrics()["cotton"], collider,
                         np.asarray(skin.vertices), np.asarray(skin.faces), 0, 0.0, False, 0.0)
    calls = []
    real = sewing.crossings
    monkeypatch.setattr(sewing, "crossings", lambda *a: calls.append(1) or real(*a))
    first = sewn.report()
    first["layer_crossings"] = -1  # the caller's copy
    second = sewn.report()
    assert calls == [1] and second["layer_crossings"] >= 0
    assert second["largest_seam_gap_m"] > 0.01  # the flat panels' seams are open
    assert second == {**first, "layer_crossings": second["layer_crossings"]}


def test_coarse_meshes_of_thin_panel_strips_get_exact_bending_stencils():
    """At 3 cm the dress's bodice has a strip 2.5 cm wide between its bust dart and armhole,
    where neither the one-ring nor the two-ring carries a quadratic: those particles fit
    over the three-ring, and the recovered gradients stay exact for linear fields."""
    from clothjax.bending import gradient_recovery

    mesh = G.mesh_pattern(G.shipped("dress"), 0.03)
    grad, _ = gradient_recovery(mesh.cloth, np.zeros(mesh.n_particles, bool))
    uv = mesh.cloth.uv
    field = 0.3 * uv[:, 0] - 1.7 * uv[:, 1] + 0.2
    g = (grad @ field).reshape(-1, 2)
    touched = np.abs(grad).sum(1).A1.reshape(-1, 2).sum(1) > 0
    np.testing.assert_allclose(g[touched], np.broadcast_to([0.3, -1.7], g[touched].shape), atol=1e-9)


def test_sewing_refuses_a_seam_tolerance_that_is_not_a_length():
    with pytest.raises(ValueError, match="seam tolerance must be a positive length"):
        G.sew(G.shipped("skirt"), cj.named_fabrics()["cotton"], seam_tolerance=0.0)


@pytest.mark.slow
def test_a_garment_sewn_on_a_coarse_mesh_first_settles_sewn_on_the_fine_one():
    """`sew(coarse=)`: the skirt sewn at 6 cm, carried onto the 3 cm mesh and settled there
    starts the fine solve sewn: it converges with its seams closed and nothing inside the
    body, and the fine solve takes fewer Newton steps than sewing the 3 cm mesh from flat."""
    cotton = cj.named_fabrics()["cotton"]
    direct = G.sew(G.shipped("skirt"), cotton, resolution=0.03)
    sewn = G.sew(G.shipped("skirt"), cotton, resolution=0.03, coarse=0.06)
    report = sewn.report()
    assert report["converged"] and np.all(np.isfinite(sewn.positions))
    assert report["coarse_newton_steps"] > 0 and direct.report()["coarse_newton_steps"] == 0
    assert report["newton_steps"] < direct.report()["newton_steps"]
    assert report["largest_seam_gap_m"] <= G.SEAM_TOLERANCE
    assert report["inside_2mm_fraction"] < 1e-3
    assert sewn.mesh.n_particles == direct.mesh.n_particles


def test_sewing_refuses_a_coarse_spacing_that_is_not_a_length():
    with pytest.raises(ValueError, match="coarse spacing must be a positive length"):
        G.sew(G.shipped("skirt"), cj.named_fabrics()["cotton"], coarse=-0.03)


@pytest.mark.slow
def test_a_pattern_that_cannot_be_meshed_coarse_is_sewn_from_flat(monkeypatch):
    """Where the coarse mesh cannot be made (a part narrower than its spacing), `sew`
    sews the fine mesh from flat: the same garment as with no coarse start, to the bit."""
    import importlib

    sewing = importlib.import_module("clothjax.garment.sew")  # the module (the package exports the function)
    real = sewing.mesh_pattern

    def coarse_fails(pattern, spacing, **kw):
        if spacing == 0.06:
            raise G.PatternError("panel 'front': a strip narrower than the spacing")
        return real(pattern, spacing, **kw)

    cotton = cj.named_fabrics()["cotton"]
    direct = G.sew(G.shipped("skirt"), cotton, resolution=0.03, coarse=None)
    monkeypatch.setattr(sewing, "mesh_pattern", coarse_fails)
    fallback = G.sew(G.shipped("skirt"), cotton, resolution=0.03, coarse=0.06)
    assert fallback.coarse_steps == 0 and fallback.steps == direct.steps
    np.testing.assert_array_equal(fallback.positions, direct.positions)


@pytest.mark.slow
def test_gradient_through_the_sewn_skirt_matches_finite_differences():
    """The shipped skirt sewn onto the mannequin: d(mean squared distance to a scan)/d(bend,
    density) through `sewn.scene` by the implicit function theorem equals central
    differences of solves continued from the sewn drape, within 2 % (issue 15's goal, on a
    whole garment; `experiments/garment_gradient.py` checks every parameter)."""
    import jax
    import jax.numpy as jnp

    fabric = cj.named_fabrics()["cotton"]
    sewn = G.sew(G.shipped("skirt"), fabric, resolution=0.05)
    x0 = jnp.asarray(sewn.positions)
    scan = cj.settle(sewn.scene, fabric.replace(bend=1.5 * fabric.bend), x0, max_steps=1500).positions
    scan = scan + jnp.asarray(np.random.default_rng(0).normal(0.0, 1e-3, scan.shape))

    def loss(f, steps):
        return jnp.mean(jnp.sum((cj.settle(sewn.scene, f, x0, max_steps=steps).positions - scan) ** 2, axis=1))

    grad = jax.grad(lambda f: loss(f, 0))(fabric)
    scaled = {"bend warp": lambda c: fabric.replace(bend=fabric.bend.at[0].multiply(c)),
              "bend weft": lambda c: fabric.replace(bend=fabric.bend.at[1].multiply(c)),
              "density": lambda c: fabric.replace(density=c * fabric.density)}
    exact = {"bend warp": grad.bend[0] * fabric.bend[0], "bend weft": grad.bend[1] * fabric.bend[1],
             "density": grad.density * fabric.density}  # dL/d(log parameter)
    for name, at in scaled.items():
        # The step: the longest of these whose central difference agrees within 1 % with the
        # next shorter one's, which is then taken (a step that moves the drape onto another
        # fold branch changes it by far more; on one branch it changes by O(h²)). Measured
        # 2026-12-25 for the density, on the drape sewn that morning: at ±1 % the loss went
        # forward −3.0e-5, backward −1.9e-6 (+1 % moved the skirt onto another branch); at
        # ±0.3 % the central difference was 3.1 % from the derivative (−1.688e-6), at ±0.1 %
        # 0.3 %. On the drape sewn since (the contact's polynomial onset): central
        # differences −1.7106e-6, −1.7098e-6, −1.7097e-6 at ±1, 0.3, 0.1 % against the
        # derivative's −1.7097e-6, while the one-sided slopes (once this test's criterion)
        # differ by the loss's curvature, 70 % of their mean at ±1 % and 2.3 % at ±0.03 %.
        previous = None
        for h in (0.01, 0.003, 0.001, 0.0003, 0.0001):
            fd = (float(loss(at(1 + h), 1500)) - float(loss(at(1 - h), 1500))) / (2 * h)
            if previous is not None and abs(fd - previous) <= 0.01 * abs(fd):
                break
            previous = fd
        else:
            pytest.fail(f"{name}: no two steps' central differences agree: every step moved the drape off its "
                        "fold branch")
        assert float(exact[name]) == pytest.approx(fd, rel=0.02), (name, h)
        assert float(exact[name]) != 0, name


def test_the_coarse_mesh_sews_against_the_mannequins_sampled_distance():
    """`sew`'s coarse start sews against `Mannequin.to_grid` (quicker to compile; the fine
    mesh settles against the formula): near the skin it is within a fraction of a
    millimetre of the formula; a body given as a mesh or a solid is used as it is."""
    import importlib

    import jax.numpy as jnp

    sewing = importlib.import_module("clothjax.garment.sew")
    body = G.Mannequin.make()
    grid = sewing._coarse_body(body)
    assert isinstance(grid, cj.GridSDF)
    skin = np.asarray(body.to_trimesh(0.02).vertices)
    near = skin + np.random.default_rng(0).normal(0.0, 5e-3, skin.shape)  # within ~1 cm of the skin
    error = np.abs(np.asarray(grid.signed_distance(jnp.asarray(near)) - body.signed_distance(jnp.asarray(near))))
    assert np.quantile(error, 0.99) < 3e-4 and error.max() < 2e-3
    solid = cj.Capsule((0, 0, 0), (1, 0, 0), 0.1)
    assert sewing._coarse_body(solid) is solid
