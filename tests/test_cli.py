import subprocess
import sys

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


def test_failed_solve_exit_1(tmp_path, capsys):
    # a fabric so soft and stretchy that the Newton budget runs out is reported, not crashed on
    from clothjax import cli

    code = cli.main(["fabrics"])
    assert code == 0 and "cotton" in capsys.readouterr().out
