"""Radiosity: diffuse interreflection as a linear system over patches (Goral et al. 1984).

Every patch i is a one-sided Lambertian polygon of area A_i, reflectance ρ_i and emission E_i;
its radiosity B_i (W/m², radiance L = B/π) solves

    B_i = E_i + ρ_i Σ_j F_ij B_j,        E_i = π·Le_i (emission radiance Le, front side only),

where F_ij, the form factor, is the fraction of the power leaving i that arrives at j:

    F_ij = 1/A_i ∫_{A_i} ∫_{A_j} cos θ_i cos θ_j / (π r²) · V(x, y) dA_j dA_i.

The package, one idea per file, in the order the method runs:
- `exact.py`: the exact form factor between two polygons (host, float64), Lambert's contour
  formula integrated adaptively — `form_factor(polygon_from, polygon_to)`;
- `kernels.py`: the same formula in JAX over all pairs of patches, tile by tile (float32);
- `shadows.py`: shadow rays between patches, the occluders that can block them, and points
  buried inside closed objects;
- `matrix.py`: the scene's form-factor matrix F = F^unoccluded · V;
- `lights.py`: point lights' direct irradiance as initial radiosity;
- `solvers.py`: Jacobi, Gauss–Seidel and progressive refinement (shooting) on the matrix;
- `shooting.py`: progressive refinement without the matrix, each shot computing its column;
- `two_level.py`: above the matrix's limit, patches gathering from clusters of patches;
- `system.py`: a meshed scene's system B = E + ρ F B;
- `vertices.py`: radiosity at the mesh's vertices for Gouraud display;
- `solution.py`: mesh, system, solve and vertices in one call (`solve_scene`); solutions are kept for
  the next view by reference.execution.kept (and on disk by the runtime: gi_oracle/runtime/solutions.py).
Images of a solution are `reference/radiosity_view.py`; the solution knows nothing of views.

**At scale.** The matrix is computed in 256 × 256 tiles of pairs; a tile skips clipping except for
the few pairs whose target straddles the source's plane, and the pairs that may be occluded are
found in compiled tiles (each occluder's box, and its plane: a pair whose centres lie on one side
of a triangle's plane, farther than the patches' radii, cannot be blocked by it) and cast in
batches of 32,768 shadow rays through `intersection.occluded` (one compiled program for any
number of rays per pair). Each kernel's calls run on all local devices at once, a host device per
core (`execution.spread`), the numbers the same on any count. That keeps the exact per-pair numbers
of the matrix up to MATRIX_MAX_PATCHES = 20,000 patches (1.6 GB of float32; 10⁴ patches take
400 MB). Beyond, a dense float32 matrix would need 4 N² bytes (40 GB at 10⁵), and two solves go
without it. Jacobi and Gauss–Seidel become two-level (`two_level.py`): hierarchical radiosity's
links (Hanrahan, Salzman & Aupperle 1991) on two levels, every patch gathering from clusters of
k × k patches of its surface (k = ⌈√(P/2000)⌉), the clusters' system B = E + ρ F B solved exactly
by the named solver, then one gather of every patch; memory and time O(P·C), C ≈ 2000 clusters
(the bundled Cornell box at 117,137 patches: 1,898 clusters, 2.2·10⁸ links). Its one
approximation beside the matrix's, a source cluster's radiosity taken constant over it, is
measured against the matrix: at 1247 patches in 354 clusters 0.7 % area-weighted |ΔB| and 0.9 %
median per patch, against 0.26 % between two matrices' shadow rays (tests/test_radiosity_two_level.py);
at 11,901 patches in the 1441 clusters of k = 3 (clusters a little larger than those of 10⁵
patches) 0.32 % and 0.37 %, power −0.2 %, in a third of the matrix's time; exact in a closed
furnace. The progressive solver shoots from one patch at a time and computes
only the column it needs (`shooting.py`; Cohen, Chen, Wallace & Greenberg 1988, form factors at
the receivers after Wallace, Elmquist & Haines 1989): memory O(N), the matrix's own form factors
and visibility estimator, so its answer is the matrix's up to the shadow rays' noise, and the
lecture's progressive pictures (B + ρ·ambient) still hold; but O(N) per shot and a shot per
patch or more to converge, so at 10⁵ patches it is a progressive preview bounded by `max_shots`.
"""

from ..meshing import polygon_normal_area
from .exact import clip_polygon, form_factor, point_form_factor
from .kernels import (FRONT_TOLERANCE, PatchArrays, _lambert, patch_arrays, point_arrays, quadrature,
                      unoccluded_form_factors)
from .lights import point_lights_irradiance
from .matrix import (MATRIX_SOURCE_RAY_BUDGET, FormFactors, blind_tiles, form_factor_matrix, form_factors,
                     may_be_occluded, may_be_occluded_grid, patch_spheres)
from .shooting import shoot_without_matrix
from .two_level import Clusters, cluster_factor, clusters, solve_two_level
from .solution import MATRIX_MAX_PATCHES, MatrixTooLarge, RadiositySolution, solve_scene
from .solvers import (DEFAULT_TOLERANCE, SOLVERS, ShootingState, SolveResult, ambient_term, displayed,
                      gauss_seidel, jacobi, progressive_passes, progressive_refinement, residual, shoot_pass, solve,
                      unshot_fraction)
from .system import RadiositySystem, build_system
from .vertices import VERTEX_MODES, vertex_adjacency, vertex_average, vertex_radiosity, vertex_weight
from .shadows import (RAYS_PER_CALL, buried, cast_shadow_rays, exposed_fraction, occluder_bounds, occluder_scene,
                      visibility)
