"""fitting: calibrate a fabric's stretch, shear and bending stiffness to measured drapes.

    import fitting
    result = fitting.fit("cantilever", "warp_strip.ply", fabric=start, free=("bend",))
    print(result.summary())
    result.save("fit.h5"); result.report("fit.png")

`fit` takes one measurement, `fit_joint` several of one fabric (warp and weft strips and a
Cusick drape). Targets are point clouds, meshes, files, or Cusick shadow contours/images
(`fitting.load_target`). Gradients come from `jax.grad` through `clothjax.settle`; the
optimiser is `jax.scipy.optimize.minimize` (BFGS) in log-parameters.
"""

from .examples import example_fabric, example_measurements
from .calibrate import FitInterrupted, FitResult, IdentifiabilityWarning, fit, fit_joint, read_checkpoint
from .parameters import FREE, Parameters
from .targets import PointCloud, ShadowContour, check_units, load_target

__all__ = [
    "FREE", "FitInterrupted", "FitResult", "IdentifiabilityWarning", "Parameters", "PointCloud", "ShadowContour",
    "check_units", "example_fabric", "example_measurements", "fit", "fit_joint", "load_target", "read_checkpoint",
]
