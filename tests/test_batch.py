"""Batch fits: a CSV of fabrics, each row one `clothjax fit`, run by the sweep engines."""

import h5py
import numpy as np
import pytest

from clothjax import sweep
from clothjax.cli import main
from fitting.batch import OUTPUTS, batch_spec

ROWS = """name,scene,kes_b,kes_g,free,fabric,density
cotton-kes,kes,"0.16,0.10",0.9,"bend_warp,bend_weft,shear",cotton,
denim-kes,kes,"0.30,0.25",1.5,"bend_warp,bend_weft,shear",denim,0.3
silk-kes,kes,0.05,,bend,silk,
"""


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """Three KES fits (no simulation: quick) run as a batch in this process."""
    folder = tmp_path_factory.mktemp("batch")
    (folder / "lab.csv").write_text(ROWS)
    assert main(["fit", "--batch", str(folder / "lab.csv"), "--out", str(folder / "fits.h5"), "--workers", "0"]) == 0
    return folder


def test_batch_rows_equal_single_fits(batch, capsys):
    r = sweep.read_results(batch / "fits.h5")
    assert list(r["parameters"]["name"]) == ["cotton-kes", "denim-kes", "silk-kes"]
    assert (r["status"] == 1).all() and (r["results"]["converged"] == 1).all()
    single = batch / "single.h5"
    assert main(["fit", "kes", "--kes-b", "0.30,0.25", "--kes-g", "1.5", "--free", "bend_warp,bend_weft,shear",
                 "--fabric", "denim", "--density", "0.3", "--out", str(single)]) in (0, 3)
    with h5py.File(single) as f:
        for name in ("bend_warp_N_m", "bend_weft_N_m", "shear_N_per_m", "density_kg_per_m2"):
            assert r["results"][name][1] == f.attrs[f"fabric/{name}"]
        assert r["results"]["shear_N_per_m_stderr"][1] == f["stderr/shear"][()]
    # a common bend factor's standard error is reported per grain; fixed parameters have none
    assert np.isfinite(r["results"]["bend_warp_N_m_stderr"][2]) and np.isnan(r["results"]["shear_N_per_m_stderr"][2])


def test_batch_writes_a_summary_csv_of_values_and_standard_errors(batch):
    lines = (batch / "fits.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["index", "name", "scene"] and all(o in header for o in OUTPUTS)
    assert len(lines) == 4 and lines[2].startswith("1,denim-kes,kes,")


def test_a_resumed_batch_runs_nothing_again(batch, capsys):
    capsys.readouterr()
    assert main(["fit", "--batch", str(batch / "lab.csv"), "--out", str(batch / "fits.h5"), "--workers", "0"]) == 0
    assert "ran 0 in" in capsys.readouterr().out


def test_batch_on_a_dask_cluster_equals_the_local_engine(batch, tmp_path):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "dask.h5"
    sweep.run_sweep(batch_spec(batch / "lab.csv"), out, sweep.DaskEngine(workers=2), progress=False)
    a, b = sweep.read_results(batch / "fits.h5"), sweep.read_results(out)
    for name in OUTPUTS:
        np.testing.assert_array_equal(a["results"][name], b["results"][name])


@pytest.mark.parametrize("text,match", [
    ("name,free\nx,bend\n", "needs a scene column"),
    ("scene,colour\nkes,red\n", "column 'colour' is not an option of a fit"),
    ("scene,out\nkes,x.h5\n", "column 'out' is not an option of a fit"),
    ("name,scene,dc,nodes\nbad,cusick,1.4,7\n", "lab.csv row 1 (bad): "),
    ("scene,target\ncantilever,missing.ply\n", "row 1: "),
    ("scene,kes_b\nkes,0.1\ntable,0.1\n", "row 2: "),
    ("scene\n", "has no rows"),
])
def test_bad_batch_files_name_the_row_and_exit_2(tmp_path, capsys, text, match):
    (tmp_path / "lab.csv").write_text(text)
    assert main(["fit", "--batch", str(tmp_path / "lab.csv"), "--out", str(tmp_path / "fits.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "fits.h5").exists()


def test_batch_and_scene_together_are_refused(tmp_path, capsys):
    (tmp_path / "lab.csv").write_text(ROWS)
    assert main(["fit", "kes", "--batch", str(tmp_path / "lab.csv"), "--out", str(tmp_path / "f.h5")]) == 2
    assert main(["fit", "--out", str(tmp_path / "f.h5")]) == 2
    assert "or --batch" in capsys.readouterr().err
    assert main(["fit", "--batch", str(tmp_path / "lab.csv"), "--free", "shear", "--out", str(tmp_path / "f.h5")]) == 2
    assert "make --free a column of the CSV" in capsys.readouterr().err
    assert main(["fit", "kes", "--kes-b", "0.1", "--workers", "2", "--out", str(tmp_path / "f.h5")]) == 2
    assert "are for --batch fits" in capsys.readouterr().err
