"""Sweeps: many independent drapes of one scene over a grid of fabrics and specimens, run on
all cores (or a Dask cluster) into one resumable HDF5 file.

    spec = clothjax.sweep.load("experiments/sweeps/smoke.toml")
    clothjax.sweep.run_sweep(spec, "smoke.h5")            # rerun: resumes
    clothjax.sweep.read_results("smoke.h5")["results"]["drape_coefficient"]
"""

from .engine import AbstractEngine, DaskEngine, LocalEngine, engine
from .run import export_csv, read_results, run_sweep
from .spec import FABRIC_PARAMETERS, OUTPUTS, SCENE_PARAMETERS, Spec, SpecError, load, parse
from .tasks import run_task, task_fabric, task_function

__all__ = ["AbstractEngine", "DaskEngine", "FABRIC_PARAMETERS", "LocalEngine", "OUTPUTS", "SCENE_PARAMETERS", "Spec",
           "SpecError", "engine", "export_csv", "load", "parse", "read_results", "run_sweep", "run_task", "task_fabric",
           "task_function"]
