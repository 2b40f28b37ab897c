"""Sweeps: the spec's tasks, the results file, resuming, the engines (local processes, Dask)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import clothjax as cj
from clothjax import sweep
from clothjax.cli import main
from clothjax.sweep import store

TESTS = Path(__file__).parent

STRIPS = {  # six quick cantilever tasks: 8 × 2 elements each, one compiled settle
    "scene": "cantilever",
    "outputs": ["chord_angle", "bending_length", "steps"],
    "fixed": {"fabric": "cotton", "elements": [8, 2], "width": 0.02},
    "axes": {"length": [0.04, 0.05, 0.06], "bending_length": [0.02, 0.03]},
}


def write_spec(path: Path, data: dict) -> Path:
    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return f'"{v}"' if isinstance(v, str) else repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for table in ("fixed", "axes"):
        lines += [f"[{table}]"] + [f"{k} = {value(v)}" for k, v in data.get(table, {}).items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------------------------ the spec
def test_tasks_are_the_product_of_the_axes_last_fastest():
    spec = sweep.parse(STRIPS)
    assert len(spec) == 6 and spec.names == ("length", "bending_length")
    assert [(spec.task(i)["length"], spec.task(i)["bending_length"]) for i in range(6)] == [
        (0.04, 0.02), (0.04, 0.03), (0.05, 0.02), (0.05, 0.03), (0.06, 0.02), (0.06, 0.03)]
    assert spec.task(5)["elements"] == [8, 2]
    assert spec.columns()["length"] == [0.04, 0.04, 0.05, 0.05, 0.06, 0.06]
    with pytest.raises(IndexError):
        spec.task(6)


def test_ranges_zips_and_csv_axes(tmp_path):
    (tmp_path / "fabrics.csv").write_text("density,bend_warp,fabric\n0.1,1e-5,cotton\n0.3,4e-5,denim\n")
    spec = sweep.parse({"scene": "cusick", "axes": {
        "fabrics": {"csv": "fabrics.csv"},
        "specimen_diameter": [0.24, 0.30, 0.36], "support_diameter": [0.15, 0.18, 0.21],
        "bending_length": {"log": [0.01, 0.04], "num": 3},
        "zip": [["specimen_diameter", "support_diameter"]]}}, tmp_path)
    assert len(spec) == 2 * 3 * 3
    assert spec.names == ("density", "bend_warp", "fabric", "specimen_diameter", "support_diameter", "bending_length")
    t = spec.task(2 * 3 * 3 - 1)
    assert (t["fabric"], t["density"], t["specimen_diameter"], t["support_diameter"]) == ("denim", 0.3, 0.36, 0.21)
    np.testing.assert_allclose([spec.task(i)["bending_length"] for i in range(3)], [0.01, 0.02, 0.04])
    assert sweep.parse({"scene": "cusick", "axes": {"density": {"linear": [0.1, 0.3], "num": 3}}}).task(1)["density"] == 0.2


@pytest.mark.parametrize("data,match", [
    ({"scene": "table"}, "scene must be"),
    ({"scene": "cusick", "axes": {"length": [0.1]}}, "unknown parameter 'length' for the cusick scene"),
    ({"scene": "cusick", "outputs": ["chord_angle"]}, "unknown output 'chord_angle'"),
    ({"scene": "cusick", "fixed": {"density": 0.2}, "axes": {"density": [0.1]}}, "'density' is set twice"),
    ({"scene": "cusick", "axes": {"density": []}}, "axis 'density' is empty"),
    ({"scene": "cusick", "axes": {"density": {"log": [0, 1], "num": 3}}}, "positive bounds"),
    ({"scene": "cusick", "axes": {"density": {"linear": [0.1], "num": 3}}}, "two finite numbers"),
    ({"scene": "cusick", "axes": {"seed": [1, 2], "density": [0.1], "zip": [["seed", "density"]]}}, "different lengths"),
    ({"scene": "cusick", "axes": {"seed": [1], "zip": [["seed", "density"]]}}, "'density', which is not an axis"),
    ({"scene": "cusick", "axes": {"f": {"csv": "missing.csv"}}}, "not found"),
    ({"scene": "cusick", "speed": 1}, "unknown key 'speed'"),
])
def test_bad_specs_name_the_problem(data, match):
    with pytest.raises(sweep.SpecError, match=match):
        sweep.parse(data)


def test_task_fabric_sets_bending_length_at_the_tasks_density():
    f = sweep.task_fabric({"fabric": "denim", "gsm": 150, "bending_length_warp": 0.03, "shear": 70})
    assert float(f.density) == pytest.approx(0.15) and float(f.shear) == 70
    np.testing.assert_allclose(f.bending_length[0], 0.03)
    np.testing.assert_allclose(f.bending_length[1], cj.named_fabrics()["denim"].replace(density=0.15).bending_length[1])
    with pytest.raises(sweep.SpecError, match="unknown fabric 'tweed'"):
        sweep.task_fabric({"fabric": "tweed"})


# ------------------------------------------------------------------------- the results file
class Interrupting(sweep.LocalEngine):
    """This process's engine, interrupted (Ctrl-C) after `after` tasks."""

    def __init__(self, after):
        super().__init__(0)
        self.after = after

    def results(self, spec_text, indices):
        for k, r in enumerate(super().results(spec_text, indices)):
            if k == self.after:
                raise KeyboardInterrupt
            yield r


@pytest.fixture(scope="module")
def strips(tmp_path_factory):
    """The six strips run without interruption in this process."""
    out = tmp_path_factory.mktemp("sweep") / "strips.h5"
    summary = sweep.run_sweep(sweep.parse(STRIPS), out, sweep.LocalEngine(0), progress=False)
    return out, summary


def test_results_are_stored_by_task_index(strips):
    out, summary = strips
    assert summary["done"] == 6 and summary["failed"] == 0 and summary["ran"] == 6
    r = sweep.read_results(out)
    assert (r["status"] == store.DONE).all() and np.isfinite(r["time_s"]).all()
    np.testing.assert_array_equal(r["parameters"]["length"], [0.04, 0.04, 0.05, 0.05, 0.06, 0.06])
    spec = sweep.parse(STRIPS)
    for i in (0, 5):  # row i is task i: the same drape made directly
        p = spec.task(i)
        d = cj.lab.cantilever(sweep.task_fabric(p), length=p["length"], width=0.02, elements=(8, 2))
        assert r["results"]["chord_angle"][i] == float(cj.lab.chord_angle(d))
    assert r["results"]["steps"].dtype == np.int64
    assert r["attrs"]["spec_sha256"] == spec.sha256 and r["attrs"]["jax_version"]
    assert not store.journal_folder(out).exists()


def test_interrupted_sweep_resumes_to_the_same_results(strips, tmp_path):
    out = tmp_path / "strips.h5"
    spec = sweep.parse(STRIPS)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, out, Interrupting(after=4), progress=False)
    assert (store.status(out) == store.DONE).sum() == 4  # finished tasks kept, in the HDF5 file itself
    with h5py.File(out) as f:
        assert (f["status"][:] == store.DONE).sum() == 4
    summary = sweep.run_sweep(spec, out, sweep.LocalEngine(0), progress=False)
    assert summary["ran"] == 2 and summary["done"] == 6
    a, b = sweep.read_results(strips[0]), sweep.read_results(out)
    for name in a["results"]:
        np.testing.assert_array_equal(a["results"][name], b["results"][name])
    again = sweep.run_sweep(spec, out, sweep.LocalEngine(0), progress=False)
    assert again["ran"] == 0


def test_a_changed_spec_is_refused(strips, tmp_path):
    changed = {**STRIPS, "axes": {**STRIPS["axes"], "length": [0.04, 0.05, 0.07]}}
    with pytest.raises(sweep.SpecError, match="different spec"):
        sweep.run_sweep(sweep.parse(changed), strips[0], sweep.LocalEngine(0), progress=False)
    # a journal left without its results file is never mixed into a new one
    orphan = tmp_path / "gone.h5"
    store.write_journal(orphan, {"index": 0, "status": "done", "outputs": {"chord_angle": 1.0}, "error": "",
                                 "time_s": 1.0, "worker": "x"})
    with pytest.raises(sweep.SpecError, match="earlier run whose gone.h5 is gone"):
        sweep.run_sweep(sweep.parse(changed), orphan, sweep.LocalEngine(0), progress=False)
    assert not orphan.exists()


def test_a_failed_drape_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(TESTS))
    spec = sweep.parse({"scene": "sweep_scenes:failing", "axes": {"density": [0.1, 0.2]}})
    summary = sweep.run_sweep(spec, tmp_path / "f.h5", sweep.LocalEngine(0), progress=False)
    assert summary["failed"] == 2
    r = sweep.read_results(tmp_path / "f.h5")
    assert list(r["status"]) == [store.FAILED] * 2
    assert r["error"][0] == "RuntimeError: settle diverged (NaN positions): check that the fabric parameters are finite"
    mixed = sweep.parse({"scene": "cantilever", "fixed": {"elements": [8, 2], "length": 0.05},
                         "axes": {"density": [0.2, -0.1]}, "outputs": ["chord_angle"]})
    sweep.run_sweep(mixed, tmp_path / "m.h5", sweep.LocalEngine(0), progress=False)
    r = sweep.read_results(tmp_path / "m.h5")
    assert list(r["status"]) == [store.DONE, store.FAILED] and "Fabric.density must be positive" in r["error"][1]
    assert np.isnan(r["results"]["chord_angle"][1]) and np.isfinite(r["results"]["chord_angle"][0])


def test_cli_export_and_bad_input(strips, tmp_path, capsys):
    assert main(["sweep", "--export", "csv", str(strips[0]), "--out", str(tmp_path / "s.csv")]) == 0
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert rows[0] == "index,length,bending_length,chord_angle,measured_bending_length,steps,status,error,time_s"
    assert len(rows) == 7 and rows[1].startswith("0,0.04,0.02,")
    capsys.readouterr()
    bad = write_spec(tmp_path / "bad.toml", {"scene": "cusick", "axes": {"length": [0.1]}})
    for args, match in [(["sweep", str(bad), "--out", str(tmp_path / "x.h5")], "unknown parameter 'length'"),
                        (["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "x.h5")], "not found"),
                        (["sweep", str(bad)], "needs --out"),
                        (["sweep", str(bad), "--out", str(tmp_path / "x.csv")], "must be an .h5 file"),
                        (["sweep", str(bad), "--out", str(tmp_path / "x.h5"), "--scheduler", "tcp://x:1"],
                         "needs --engine dask")]:
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert match in err and "\n" not in err
    assert not (tmp_path / "x.h5").exists()


# ------------------------------------------------------------------------ engines, kills
def _wait_for_done(out: Path, at_least: int, proc, timeout: float = 300) -> None:
    end = time.time() + timeout
    while time.time() < end:
        assert proc.poll() is None, proc.communicate()
        if out.exists() and (store.status(out) == store.DONE).sum() >= at_least:
            return
        time.sleep(0.2)
    raise AssertionError("the sweep made no progress")


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """`clothjax sweep` on two worker processes, SIGKILLed (with its workers) after two
    tasks, then rerun to completion; and the worker-crash scene beside it. The four longer
    strips wait for a gate file that appears only after the kill (`sweep_scenes.gated`), so
    the kill finds exactly two tasks done."""
    folder = tmp_path_factory.mktemp("killed")
    gate = folder / "gate"
    spec_path = write_spec(folder / "strips.toml", {
        **STRIPS, "scene": "sweep_scenes:gated", "fixed": {**STRIPS["fixed"], "gate": str(gate), "open_length": 0.045}})
    out = folder / "strips.h5"
    command = [sys.executable, "-m", "clothjax.cli", "sweep", str(spec_path), "--out", str(out), "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)
    _wait_for_done(out, 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = int((store.status(out) == store.DONE).sum())
    gate.touch()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    return out, kept, done


def test_sigkilled_sweep_resumes_without_losing_or_repeating_tasks(killed_and_resumed):
    out, kept, done = killed_and_resumed
    assert kept == 2
    assert "resuming" in done.stderr and f"ran {6 - kept} in" in done.stdout
    r = sweep.read_results(out)
    assert (r["status"] == store.DONE).all()


def test_dask_engine_equals_local_engine_bit_for_bit_and_survives_a_killed_worker(killed_and_resumed, tmp_path,
                                                                                  monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.syspath_prepend(str(TESTS))
    crashing = {**STRIPS, "scene": "sweep_scenes:crash_once",
                "fixed": {**STRIPS["fixed"], "marker": str(tmp_path / "crashed"), "crash_length": 0.05}}
    out = tmp_path / "dask.h5"
    summary = sweep.run_sweep(sweep.parse(crashing), out, sweep.DaskEngine(workers=2), progress=False)
    assert (tmp_path / "crashed").exists()  # a worker did die mid-task
    assert summary["done"] == 6, sweep.read_results(out)["error"]
    local, remote = sweep.read_results(killed_and_resumed[0]), sweep.read_results(out)
    for name in local["results"]:
        np.testing.assert_array_equal(local["results"][name], remote["results"][name])


def test_local_engine_reruns_the_task_of_a_worker_that_died(tmp_path, monkeypatch, killed_and_resumed):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.syspath_prepend(str(TESTS))
    crashing = {**STRIPS, "scene": "sweep_scenes:crash_once",
                "fixed": {**STRIPS["fixed"], "marker": str(tmp_path / "crashed"), "crash_length": 0.06}}
    out = tmp_path / "local.h5"
    summary = sweep.run_sweep(sweep.parse(crashing), out, sweep.LocalEngine(2), progress=False)
    assert (tmp_path / "crashed").exists() and summary["done"] == 6
    a, b = sweep.read_results(killed_and_resumed[0]), sweep.read_results(out)
    for name in a["results"]:
        np.testing.assert_array_equal(a["results"][name], b["results"][name])


def _atlas_results(D, c, rho, dc, nodes):
    import json

    n = len(dc)
    return {"status": np.ones(n, int), "attrs": {"spec": json.dumps({"fixed": {"support_diameter": 0.18}})},
            "parameters": {"specimen_diameter": np.asarray(D, float), "bending_length": np.asarray(c, float),
                           "density": np.asarray(rho, float)},
            "results": {"drape_coefficient": np.asarray(dc, float), "node_count": np.asarray(nodes, int)}}


def test_drape_atlas_measures_the_similarity_law_and_its_control(tmp_path):
    """The atlas's analysis on drapes made to obey DC = f((R − r)/c) exactly, plus a density
    term in the atlas that the control (membrane ∝ ρ) does not have: it finds the collapse
    on the overhang ratio, not on R/c, the atlas's spread over density and none in the control."""
    sys.path.insert(0, str(TESTS.parent / "experiments"))
    try:
        import drape_atlas
    finally:
        sys.path.pop(0)
    D, c, rho = (g.ravel() for g in np.meshgrid([0.24, 0.30, 0.36], np.geomspace(0.01, 0.04, 6),
                                                 np.linspace(0.05, 0.35, 4), indexing="ij"))
    law = lambda D, c: 1 / (1 + ((D / 2 - 0.09) / c / 3) ** 2)  # noqa: E731
    atlas = _atlas_results(D, c, rho, law(D, c) - 0.1 * (rho - 0.2), np.full(len(D), 6))
    m = np.isclose(D, 0.30)
    control = _atlas_results(D[m], c[m], rho[m], law(D[m], c[m]), np.full(m.sum(), 6))
    a = drape_atlas.analyse(atlas, control)
    assert a["collapse_rms_overhang_over_c"] < 0.02 < a["collapse_rms_R_over_c"]
    thirty = next(s for s in a["sizes"] if np.isclose(s["specimen_diameter"], 0.30))
    assert thirty["dc_spread_over_density_median"] == pytest.approx(0.03)
    assert a["control"]["dc_spread_over_density_max"] < 1e-12
    assert a["control"]["drapes"] == m.sum()
    drape_atlas.figure(a, tmp_path / "atlas.png")
    assert (tmp_path / "atlas.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="one specimen size"):
        drape_atlas.analyse(atlas, atlas)
