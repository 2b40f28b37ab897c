"""The seed paper's garment system: sewing patterns, their meshes, and sewing them.

Data flows one way: `Pattern` (panels, stitches; read from GarmentCode files, or drafted
from body measurements by `library`: the shipped skirt, shirt and dress) → `mesh_pattern`
(a `GarmentMesh`: particles matched along the stitches; unplaced panels first `arrange`d round
the body's parts) → `garment_scene` (a `Scene` with
the seams as zero-length springs) → `settle` / `simulate` → `Drape`; `sew` runs the whole
chain onto a body (the `Mannequin` or a `load_body` mesh) and returns a `SewnGarment`.
A pattern never knows about particles; a scene never knows about patterns.
"""

from .arrange import PARTS, Arrangement, BodyPart, arrange, body_parts, infer_arrangement
from .body import body_collider, load_body
from .garmentcode import from_spec, read_garmentcode, to_spec, write_garmentcode
from .mannequin import Mannequin
from .library import SHIPPED, a_line_skirt, dress, pleated_skirt, shipped, t_shirt
from .meshing import GarmentMesh, mesh_pattern, pieces, transfer
from .pattern import (Arc, CubicBezier, Cylinder, Edge, Fold, Line, Panel, Pattern, PatternError, QuadraticBezier, SeamSide,
                      Stitch, dart, knife_pleat)
from ..friction import FRICTION
from .sew import COARSE_SPACING, FRICTION_ROUND, SEAM_STIFFNESS, SEAM_TOLERANCE, SewnGarment, body_and_mesh, garment_scene, seam_springs, sew

__all__ = [
    "PARTS", "Arrangement", "BodyPart", "Cylinder", "arrange", "body_parts", "infer_arrangement",
    "SHIPPED", "SewnGarment", "a_line_skirt", "body_and_mesh", "dress", "pleated_skirt", "sew", "shipped", "t_shirt",
    "Arc", "CubicBezier", "Edge", "Fold", "GarmentMesh", "Line", "Mannequin", "Panel", "Pattern", "PatternError", "QuadraticBezier",
    "COARSE_SPACING", "FRICTION", "FRICTION_ROUND", "SEAM_STIFFNESS", "SEAM_TOLERANCE", "SeamSide", "Stitch", "body_collider", "dart", "from_spec", "garment_scene", "knife_pleat",
    "load_body",
    "mesh_pattern", "pieces", "transfer",
    "read_garmentcode", "seam_springs", "to_spec", "write_garmentcode",
]
