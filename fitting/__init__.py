"""fitting: calibrate a fabric's stretch, shear and bending stiffness to measured drapes.

    import fitting
    result = fitting.fit("cantilever", "warp_strip.ply", fabric=start, free=("bend",))
    print(result.summary())
    result.save("fit.h5"); result.report("fit.png")

`fit` takes one measurement, `fit_joint` several of one fabric (tensile and bias-extension
records, warp and weft strips, a Cusick drape, a scan of a sewn garment, registered or a point cloud:
`fit("garment", scan, garment=sewn, ...)`, see `fitting.garments`; `examples.fit_five`
fits all five stiffnesses).
Targets are point clouds, meshes, files, Cusick shadow contours/images
(`fitting.load_target`), and force–extension records or shear angles (`ForceExtension`,
`ShearAngles`, `read_readings`), and the numbers labs report: bending lengths, KES-F
readings and the Cusick drape coefficient (`BendingLength`, `KES`, `DrapeCoefficient`).
Gradients come from `jax.grad` through `clothjax.settle`; the optimiser is `jax.scipy.optimize.minimize` (BFGS) in log-parameters,
except for garment scenes, whose loss jumps between fold patterns: they are minimised by a gradient-only BFGS
(`calibrate._gradient_only`).
"""

from .examples import example_fabric, example_measurements
from .calibrate import FitInterrupted, FitResult, IdentifiabilityWarning, fit, fit_joint, read_checkpoint
from .parameters import AXES, FREE, Parameters
from .targets import (KES, BendingLength, DrapeCoefficient, ForceExtension, PointCloud, ShadowContour, ShearAngles,
                      check_units, load_target, read_readings)

__all__ = [
    "AXES", "BendingLength", "DrapeCoefficient", "KES", "FREE", "FitInterrupted", "ForceExtension", "ShearAngles", "read_readings", "FitResult", "IdentifiabilityWarning", "Parameters", "PointCloud", "ShadowContour",
    "check_units", "example_fabric", "example_measurements", "fit", "fit_joint", "load_target", "read_checkpoint",
]
