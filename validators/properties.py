"""The laws every implementation of the student functions (docs/student_functions.md) must obey, written once in the words of the maths.

The harness (the implementation under test, its answers read as numbers, the registry) is
validators/harness.py; the laws live one family per file: laws_optics.py (reflect, refract,
fresnel_dielectric), laws_intersection.py (intersect_sphere, intersect_triangle), laws_mesh.py
(intersect_mesh), laws_shading.py (shade_phong). Importing this module registers them all in
`PROPERTIES`, in the contract's order. The same laws judge the oracle (tests/), a student's module
or program (validators/check.py, `gi-oracle check`) and any renderer's own code (the pytest plugin).
"""

from . import laws_optics, laws_intersection, laws_shading, laws_mesh  # noqa: F401  (registers the laws)
from . import strategies as S  # noqa: F401
from .harness import (FUNCTIONS, NOT_EXERCISED, PRECISIONS, PROPERTIES, REQUIRED, ROBUSTNESS, SIGNATURES,  # noqa: F401
                      UNDECIDABLE, Call, Property, Subject, Violation, as_distance, as_hit, as_mesh_hit, as_scalar,
                      as_vector, escape, fmt, implementation_functions, law, properties_of, require, tolerances)
from .laws_intersection import TriangleCase, sphere_roots, triangle_case  # noqa: F401
from .laws_optics import FRESNEL_45, fresnel_reflectance  # noqa: F401
from .laws_shading import local_model  # noqa: F401

_ORDER = {name: k for k, name in enumerate(FUNCTIONS)}
PROPERTIES.sort(key=lambda p: _ORDER[p.function])  # stable: each function's laws keep their order


def oracle_implementation():
    """The reference implementation (validators/oracle.py, the one adapter to gi_oracle.reference)."""
    from .oracle import oracle_implementation as build

    return build()
