import subprocess
import sys

import numpy as np
import pytest

from clothjax.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "clothjax.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize("args,match", [
    (["drape", "cantilever", "--out", "{d}/x.h5", "--bend=-1e-5"], "Fabric.bend must be positive"),
    (["drape", "cantilever", "--out", "{d}/x.h5", "--density", "nan"], "Fabric.density must be finite"),
    (["drape", "cantilever", "--out", "{d}/x.h5", "--stretch", "1,2,3"], "warp,weft"),
    (["drape", "cusick", "--out", "{d}/x.txt"], "unknown output format"),
    (["drape", "cusick", "--out", "{d}/no/x.h5"], "does not exist"),
    (["drape", "table", "--out", "{d}/x.h5"], "invalid choice"),
    (["drape", "cantilever", "--out", "{d}/x.h5", "--fabric", "tweed"], "unknown fabric"),
    (["drape", "cantilever", "--out", "{d}/x.h5", "--length=-0.1"], "positive length"),
    (["drape", "cusick", "--out", "{d}/x.h5", "--resolution", "0.5"], "too coarse"),
    (["drape", "cusick", "--out", "{d}/x.h5", "--mesh", "hexagons"], "invalid choice"),
])
def test_bad_arguments_one_line_exit_2_no_file(tmp_path, capsys, args, match):
    args = [a.format(d=tmp_path) for a in args]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert match in err and "\n" not in err and "Traceback" not in err
    assert not any(p.suffix in (".h5", ".txt") for p in tmp_path.rglob("*"))


def test_drape_writes_file(tmp_path):
    out = tmp_path / "strip.h5"
    proc = run("drape", "cantilever", "--out", str(out), "--length", "0.05", "--bend", "2e-5,1e-5",
               "--direction", "weft")
    assert proc.returncode == 0, proc.stderr
    assert "chord angle" in proc.stdout and out.exists()


def test_a_long_strip_is_draped_on_a_mesh_graded_for_its_fabric(tmp_path, capsys):
    import h5py

    out = tmp_path / "strip.h5"  # 15 cm of cotton: 7.5 bending lengths
    assert main(["drape", "cantilever", "--out", str(out), "--length", "0.15"]) == 0
    with h5py.File(out) as f:
        u = np.unique(np.asarray(f["uv"])[:, 0])
    steps = np.diff(u[u >= 0])
    assert len(steps) == 32 and steps[-1] > 10 * steps[0]  # finest at the clamp, same element count
    assert "chord angle" in capsys.readouterr().out


def test_drape_on_an_irregular_mesh(tmp_path, capsys):
    out = tmp_path / "strip.obj"
    assert main(["drape", "cantilever", "--out", str(out), "--length", "0.03", "--mesh", "delaunay"]) == 0
    assert "chord angle" in capsys.readouterr().out and out.exists()


def test_failed_solve_exit_1(tmp_path, capsys):
    # a solve whose Newton budget runs out is reported in one line, not crashed on, and
    # leaves no files (it checked `clothjax fabrics` instead until 2026-12-25)
    from clothjax import cli

    code = cli.main(["garment", "skirt", "--resolution", "0.05", "--max-steps", "1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1 and list(tmp_path.iterdir()) == []
    assert err.splitlines()[-1].startswith("clothjax: failed: the garment did not settle within 1 Newton steps")
    assert "Traceback" not in err


def test_fabrics_lists_the_named_fabrics(capsys):
    from clothjax import cli

    code = cli.main(["fabrics"])
    assert code == 0 and "cotton" in capsys.readouterr().out


def test_the_command_ends_at_once_with_its_output_and_exit_status(tmp_path):
    """`python -m clothjax.cli` (`cli.run`) leaves by `os._exit` after `main`: its piped
    output is still complete, and its exit status is `main`'s."""
    listed = run("fabrics")
    import clothjax as cj

    assert listed.returncode == 0 and listed.stdout.count("bending length") == len(cj.named_fabrics())
    assert listed.stdout.endswith("\n") and listed.stderr == ""
    bad = run("drape", "cantilever", "--out", str(tmp_path / "x.h5"), "--bend=-1e-5")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Fabric.bend must be positive" in bad.stderr


# ------------------------------------------------------------------------------ clothjax fit
@pytest.fixture(scope="module")
def strip_scan(tmp_path_factory):
    import numpy as np
    import trimesh

    import clothjax as cj
    from fitting.examples import reference_strip

    drape = reference_strip(cj.named_fabrics()["cotton"])  # finer than the fit's mesh, as a real strip
    pts, _ = trimesh.sample.sample_surface(drape.to_trimesh(), 1200, seed=0)
    pts = pts[pts[:, 0] > 0][:300] + np.random.default_rng(0).normal(0, 5e-4, (300, 3))
    path = tmp_path_factory.mktemp("scan") / "warp.xyz"
    np.savetxt(path, pts)
    return path


@pytest.mark.slow
def test_fit_interrupt_resume(tmp_path, strip_scan):
    import signal

    out = tmp_path / "fit.h5"
    cmd = [sys.executable, "-m", "clothjax.cli", "fit", "cantilever", "--target", str(strip_scan),
           "--bend", "6e-5", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:  # interrupt once the fit is under way
        if "eval   2" in line:
            proc.send_signal(signal.SIGINT)
            break
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "resume" in err and "Traceback" not in err
    assert not out.exists() and (tmp_path / "fit.checkpoint.h5").exists()

    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "bend_warp" in done.stdout and "±" in done.stdout and "bending length" in done.stdout
    assert out.exists() and (tmp_path / "fit.png").exists() and not (tmp_path / "fit.checkpoint.h5").exists()
    import h5py

    with h5py.File(out) as f:
        assert f.attrs["fabric/bend_warp_N_m"] == pytest.approx(1.6e-5, rel=0.03)
        assert f["history/eval"][0] == 1 and len(f["history/loss"]) > 2  # the history carried over


@pytest.mark.parametrize("target,match", [
    ("missing.ply", "no such file"), ("bad.xyz", "NaN"), ("mm.xyz", "millimetres"),
])
def test_fit_bad_target(tmp_path, capsys, strip_scan, target, match):
    import numpy as np

    pts = np.loadtxt(strip_scan)
    np.savetxt(tmp_path / "mm.xyz", pts * 1e3)
    pts[3, 1] = np.nan
    np.savetxt(tmp_path / "bad.xyz", pts)
    code = main(["fit", "cantilever", "--target", str(tmp_path / target), "--out", str(tmp_path / "f.h5")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and match in err and "\n" not in err
    assert not (tmp_path / "f.h5").exists() and not (tmp_path / "f.png").exists()


def test_fit_bad_free(tmp_path, capsys, strip_scan):
    code = main(["fit", "cantilever", "--target", str(strip_scan), "--free", "bend,colour",
                 "--out", str(tmp_path / "f.h5")])
    assert code == 2 and "unknown parameter 'colour'" in capsys.readouterr().err


def test_the_simulator_never_imports_fitting():
    """`fit` and `demo` come from the fitting package through the "clothjax.commands" entry
    points; no module of clothjax imports fitting (the data flows one way)."""
    import ast
    from pathlib import Path

    import clothjax
    from clothjax import cli

    for path in Path(clothjax.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            assert not any(n.split(".")[0] == "fitting" for n in names), f"{path.name} imports fitting"
    commands = cli._parser()._subparsers._group_actions[0].choices
    assert {"drape", "fabrics", "fit", "demo"} <= set(commands)


def test_a_failed_solve_ends_its_progress_line_before_the_error_is_printed(capsys):
    """The progress line is overwritten in place (no newline); a solve that fails ends it, so
    the command line's one-line error starts a line of its own."""
    from clothjax.cli import Progress

    with pytest.raises(RuntimeError), Progress("skirt") as progress:
        progress(1, 190.0, 0.0, 1.0)
        raise RuntimeError("the garment did not settle")
    assert capsys.readouterr().err == "\r  skirt: Newton step    1, largest force 1.90e+02 N\n"
    with Progress("skirt") as progress:  # nothing printed: nothing to end
        pass
    assert capsys.readouterr().err == ""
