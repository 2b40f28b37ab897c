"""clothjax: a differentiable mass-spring cloth in JAX + diffrax for calibrating fabrics."""

import jax

# Static drapes balance stretch stiffnesses of ~10⁴ N/m against gravity forces of ~10⁻⁵ N
# per particle: the membrane strains (~10⁻⁴) are only resolved in double precision.
jax.config.update("jax_enable_x64", True)
# The banded factorisations run on the host. With CPU async dispatch, a `pure_callback`
# can wait for one of its own argument buffers while holding XLA's only worker thread, and
# the solve hangs for good (seen here on one core, in 2 of 3 Cusick runs; jax-ml/jax#25861).
# The solves and the fits' optimiser now call FFI targets (`clothjax.hostcall`) instead;
# synchronous dispatch costs nothing measurable for our jitted calls, so it stays as the guard.
jax.config.update("jax_cpu_enable_async_dispatch", False)

__version__ = "0.1.0"

from .compiled import persistent_cache  # noqa: E402

# Compiled programs are kept between processes (in ~/.cache/clothjax/jax; CLOTHJAX_CACHE
# names another directory, or "off"): a second run loads what the first compiled.
persistent_cache()

from . import garment, lab, mesh, sweep  # noqa: E402
from .compiled import LRUJit, cache_directory, lru_jit  # noqa: E402
from .constraints import limit_elongation  # noqa: E402
from .collision import SelfCollision, crossings, point_triangle_distance  # noqa: E402
from .creases import CREASE_WIDTH, Creases, fold_angles  # noqa: E402
from .contact import Capsule, Collider, Contact, GridSDF, Plane, Sphere, SupportDisc  # noqa: E402
from .drape import Drape, load  # noqa: E402
from .dynamics import SymplecticEuler, Trajectory, cloth_term, simulate, stable_time_step, total_energy, vector_field  # noqa: E402
from .bending import AbstractBending, Bending, StructuredBending  # noqa: E402
from .elements import AbstractElements, AbstractSprings, OffsetSprings, Springs, StretchShear  # noqa: E402
from .fabric import GRAVITY, Fabric, named_fabrics  # noqa: E402
from .mesh import Cloth, MeshError  # noqa: E402
from .scene import Scene  # noqa: E402
from .tethers import Tethers  # noqa: E402
from .friction import Friction  # noqa: E402
from .solve import Equilibrium, GradientWarning, SettleError, precompile_settle, settle  # noqa: E402

__all__ = [
    "LRUJit", "cache_directory", "lru_jit", "persistent_cache",
    "GRAVITY", "AbstractBending", "AbstractElements", "AbstractSprings", "Bending", "CREASE_WIDTH", "Capsule", "Cloth", "Collider", "Contact", "Creases", "Drape",
    "Equilibrium", "Fabric", "Friction", "GradientWarning", "GridSDF", "MeshError", "OffsetSprings", "Plane", "Scene", "SelfCollision", "SettleError", "Sphere", "Springs", "StretchShear", "StructuredBending",
    "SupportDisc", "SymplecticEuler", "Tethers", "Trajectory", "cloth_term", "crossings", "fold_angles", "garment", "lab", "limit_elongation", "load", "mesh",
    "named_fabrics", "point_triangle_distance", "precompile_settle", "settle", "simulate", "stable_time_step", "sweep", "total_energy", "vector_field",
]
