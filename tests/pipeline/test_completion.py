import numpy as np
import pytest

from services.worker.pipeline.completion import complete_surface, observed_flags
from services.worker.pipeline.completion.grid import triangulate_grid
from services.worker.pipeline.completion.terrain import fill_region, fit_inverse_depth_plane
from services.worker.pipeline.metrics.completion import completion_metrics, topology_metrics
from services.worker.pipeline.params import CloudParams, CompletionParams
from shared.errors import DegenerateGeometryError, NoValidDepthError
from shared.schemas import STUDY_CALIBRATION, CompletionMethod

CALIB = STUDY_CALIBRATION.rescaled(160, 120)
PARAMS = CompletionParams()
CLOUD = CloudParams()
#: At 160×120 the study's stride 2 spaces points ~0.009 × diagonal apart, under half the alpha
#: radius (0.02 × diagonal), and the alpha shape keeps almost nothing; stride 1 restores the
#: point density a 640×480 map has.
DENSE = CloudParams(stride=1)
NORMAL = np.array([0.1, 0.5, -0.86]) / np.linalg.norm([0.1, 0.5, -0.86])
OFFSET = -2.0
CONCRETE = [m for m in CompletionMethod if m is not CompletionMethod.default]


def rays(calib=CALIB):
    vv, uu = np.mgrid[0 : calib.height, 0 : calib.width].astype(np.float64)
    return np.stack([(uu - calib.cx) / calib.fx, -(vv - calib.cy) / calib.fy, np.ones_like(uu)], axis=-1)


def hole_mask(calib=CALIB, radius=0.2):
    vv, uu = np.mgrid[0 : calib.height, 0 : calib.width]
    return np.hypot(uu - calib.width / 2, vv - calib.height / 2) < radius * calib.height


@pytest.fixture(scope="module")
def plane_case():
    true = (OFFSET / (rays() @ NORMAL)).astype(np.float32)
    return true, np.where(hole_mask(), np.nan, true).astype(np.float32)


@pytest.fixture(scope="module")
def sphere_case():
    """A dome (sphere of radius 2.8 m, centre 4 m ahead, filling the view) with a hole."""
    r = rays()
    d = r / np.linalg.norm(r, axis=-1, keepdims=True)
    centre, radius = np.array([0.0, 0.0, 4.0]), 2.8
    b = d @ centre
    t = b - np.sqrt(b**2 - (centre @ centre - radius**2))
    true = (t * d[..., 2]).astype(np.float32)
    return true, np.where(hole_mask(), np.nan, true).astype(np.float32), centre, radius


@pytest.mark.parametrize("method", CONCRETE, ids=lambda m: m.value)
def test_each_method_on_sphere_with_hole(sphere_case, method):
    _, depth, centre, radius = sphere_case
    result = complete_surface(depth, CALIB, method, PARAMS, DENSE)
    mesh = result.mesh
    # The study's alpha shape fragments on smooth noise-free clouds (its ~780 pieces); the rest are whole.
    assert mesh.n_faces > (0 if method is CompletionMethod.alpha else 1000)
    assert mesh.faces.dtype == np.int64 and mesh.vertices.dtype == np.float64
    assert mesh.faces.min() >= 0 and mesh.faces.max() < mesh.n_vertices
    assert mesh.observed.dtype == np.bool_ and mesh.observed.any()
    diag = np.linalg.norm(np.ptp(result.visible_points, axis=0))
    # Observed geometry stays on the sphere for every method.
    err = np.abs(np.linalg.norm(mesh.vertices[mesh.observed] - centre, axis=1) - radius)
    assert np.median(err) < 0.01 * diag
    assert result.info["method"] == method.value
    assert set(result.timings) == {"cloud", "mesh", "flags"}
    # Only terrain claims one edge-connected piece, and the claim holds.
    assert result.one_piece == (method is CompletionMethod.terrain)
    if result.one_piece:
        counted = topology_metrics(mesh.vertices, mesh.faces)
        assert counted["components"] == 1 and counted["lcc"] == 1.0
        assert topology_metrics(mesh.vertices, mesh.faces, one_piece=True) == counted


def test_alpha_fails_on_an_exact_plane(plane_case):
    # Every Delaunay tetrahedron of coplanar points is flat (infinite circumradius): the study's
    # alpha shape has nothing to keep, and says so instead of returning an empty mesh.
    _, depth = plane_case
    with pytest.raises(DegenerateGeometryError, match="no faces"):
        complete_surface(depth, CALIB, CompletionMethod.alpha, PARAMS, CLOUD)


@pytest.mark.parametrize("method", [CompletionMethod.terrain, CompletionMethod.diffusion], ids=lambda m: m.value)
def test_grid_methods_fill_the_hole(plane_case, method):
    _, depth = plane_case
    mesh = complete_surface(depth, CALIB, method, PARAMS, CLOUD).mesh
    assert (~mesh.observed).any()
    assert topology_metrics(mesh.vertices, mesh.faces)["components"] == 1


def test_terrain_reproduces_plane_in_hole(plane_case):
    true, depth = plane_case
    mesh = complete_surface(depth, CALIB, CompletionMethod.terrain, PARAMS, CLOUD).mesh
    # A scene plane is linear in inverse depth: the fill is exact up to float error.
    np.testing.assert_allclose(mesh.vertices @ NORMAL, OFFSET, atol=1e-6)
    hole_points = (rays() * true[..., None])[hole_mask()]
    from scipy.spatial import cKDTree

    gap, _ = cKDTree(mesh.vertices).query(hole_points)
    pixel = 2.0 * true.max() / CALIB.fx
    assert gap.max() < 2.0 * PARAMS.terrain_stride * pixel


def test_terrain_fills_sphere_hole_within_tolerance(sphere_case):
    _, depth, centre, radius = sphere_case
    result = complete_surface(depth, CALIB, CompletionMethod.terrain, PARAMS, CLOUD)
    mesh = result.mesh
    err = np.abs(np.linalg.norm(mesh.vertices - centre, axis=1) - radius)
    assert topology_metrics(mesh.vertices, mesh.faces)["components"] == 1
    assert err[mesh.observed].max() < 2e-3
    # The hidden cap (0.4 of the height across) is bridged within 2 cm of the true sphere.
    assert err[~mesh.observed].max() < 0.02


def test_terrain_beats_diffusion_on_sphere(sphere_case):
    _, depth, centre, radius = sphere_case

    def hidden_error(method):
        mesh = complete_surface(depth, CALIB, method, PARAMS, CLOUD).mesh
        return np.abs(np.linalg.norm(mesh.vertices - centre, axis=1) - radius)[~mesh.observed].mean()

    assert hidden_error(CompletionMethod.terrain) < 0.5 * hidden_error(CompletionMethod.diffusion)


def test_default_resolves_to_terrain(plane_case):
    _, depth = plane_case
    a = complete_surface(depth, CALIB, CompletionMethod.default, PARAMS, CLOUD)
    b = complete_surface(depth, CALIB, CompletionMethod.terrain, PARAMS, CLOUD)
    assert a.info["method"] == "terrain"
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)


@pytest.mark.parametrize("method", CONCRETE, ids=lambda m: m.value)
def test_deterministic(sphere_case, method):
    depth = sphere_case[1]
    a = complete_surface(depth, CALIB, method, PARAMS, DENSE).mesh
    b = complete_surface(depth, CALIB, method, PARAMS, DENSE).mesh
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_all_nan_depth_raises():
    depth = np.full((CALIB.height, CALIB.width), np.nan, dtype=np.float32)
    with pytest.raises(NoValidDepthError, match="no valid pixels"):
        complete_surface(depth, CALIB, CompletionMethod.terrain, PARAMS, CLOUD)


def test_too_few_points_raises():
    depth = np.full((CALIB.height, CALIB.width), np.nan, dtype=np.float32)
    depth[:4, :4] = 2.0
    with pytest.raises(DegenerateGeometryError):
        complete_surface(depth, CALIB, CompletionMethod.alpha, PARAMS, CLOUD)


def test_terrain_cuts_occlusion_curtain_but_keeps_one_surface():
    # A box 1 m away in front of a wall 3 m away: a grid mesh would hang a curtain between them.
    depth = np.full((CALIB.height, CALIB.width), 3.0, dtype=np.float32)
    depth[40:80, 60:100] = 1.0
    result = complete_surface(depth, CALIB, CompletionMethod.terrain, PARAMS, CLOUD)
    z = result.mesh.vertices[result.mesh.faces][..., 2]
    assert (z.max(axis=1) / z.min(axis=1)).max() <= PARAMS.terrain_max_depth_ratio
    assert topology_metrics(result.mesh.vertices, result.mesh.faces)["components"] == 1
    assert result.info["cut_faces"] > 0


def test_triangulate_grid_faces_the_camera():
    depth = np.full((5, 6), 2.0)
    vv, uu = np.mgrid[0:5, 0:6].astype(np.float64)
    points = np.stack([uu * 0.1, -vv * 0.1, depth], axis=-1)
    valid = np.ones((5, 6), dtype=bool)
    valid[0, 0] = False
    vertices, faces, index = triangulate_grid(points, valid)
    assert vertices.shape == (29, 3) and index[0] == 1
    assert faces.shape[0] == 2 * 4 * 5 - 1  # the corner cell keeps the one triangle of its 3 corners
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (normals[:, 2] < 0).all()  # toward the camera at the origin, which looks along +z


def test_fit_inverse_depth_plane_ignores_outliers():
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 100, 2000), rng.uniform(0, 100, 2000)
    w = 0.01 * u - 0.002 * v + 0.5
    w[:100] += 1.0  # a rock
    np.testing.assert_allclose(fit_inverse_depth_plane(u, v, w), [0.01, -0.002, 0.5], atol=1e-9)


def test_fill_region_bounds_border_extrapolation():
    observed = np.zeros((20, 40), dtype=bool)
    observed[:, :20] = True
    observed[8:12, 8:12] = False  # an enclosed hole
    region = fill_region(observed, max_distance_cells=5)
    assert region[8:12, 8:12].all()
    assert region[:, 20:25].all() and not region[:, 26:].any()


def test_observed_flags_threshold():
    visible = np.c_[np.linspace(0, 1, 101), np.zeros(101), np.zeros(101)]
    flags = observed_flags(np.array([[0.5, 0.005, 0.0], [0.5, 0.05, 0.0]]), visible, 0.01)
    np.testing.assert_array_equal(flags, [True, False])


# --- failure modes of a trend extrapolation: a wide edge band over terrain whose slope changes


def _band_case(terrain):
    from benchmarks import ablation_cases as ac

    band = ac.Spec("band", (("side", 0.0), ("fraction", 1.0 / 3.0)))
    return ac.make_case(terrain, band)


def _chamfer(case, method):
    result = complete_surface(case.depth, case.calib, method, PARAMS, CLOUD)
    m = completion_metrics(result.mesh.vertices, result.mesh.faces, case.reference)
    return m["chamfer"], result


#: A steep sinusoidal ridge (0.37 m, 1.25 m wavelength) whose crest lies inside the band: the
#: slope at the band's edge reverses within it, and continuing it overshoots (the old default
#: scored 0.110 against diffusion's 0.042 here).
RIDGE = {"amp": 0.374, "wavelength": 1.248, "phase": 1.350, "theta": 0.187, "tx": -0.071, "ty": 0.109}
#: A smooth 0.29 m step whose top flattens inside the band (old default 0.0127 vs 0.0087).
STEP = {"height": 0.289, "width": 0.122, "offset": -0.018, "theta": -0.376, "tx": -0.035, "ty": -0.111}


@pytest.mark.parametrize(("kind", "values"), [("ridge", RIDGE), ("step", STEP)], ids=["ridge", "step"])
def test_edge_band_does_not_overshoot(kind, values):
    from benchmarks import ablation_cases as ac

    case = _band_case(ac.Spec(kind, tuple((k, float(v)) for k, v in values.items())))
    ours, result = _chamfer(case, CompletionMethod.default)
    theirs, _ = _chamfer(case, CompletionMethod.diffusion)
    assert ours <= 1.05 * theirs
    assert topology_metrics(result.mesh.vertices, result.mesh.faces)["components"] == 1


#: Family case crater/band#21 (seeds never tuned on): a 0.36 m deep crater of radius 0.52 m sits
#: under a bottom edge band 44 % of the height.  Its wall curves inside the band, so the trend
#: is wrong beyond about λ; smoothing the blend weight together with the observed cells' weight
#: of 1 carried it to ~1.5 λ (1.055 × diffusion's Chamfer).
CRATER = {
    "depth": 0.35917,
    "radius": 0.52273,
    "rim": 0.01442,
    "x0": 0.58047,
    "y0": -0.4315,
    "tx": -0.0837,
    "ty": -0.01437,
}


def test_wide_bottom_band_over_a_crater_keeps_the_trend_within_its_reach():
    from benchmarks import ablation_cases as ac

    case = ac.make_case(
        ac.Spec("crater", tuple((k, float(v)) for k, v in CRATER.items())),
        ac.Spec("band", (("side", 3.0), ("fraction", 0.43921))),
    )
    ours, result = _chamfer(case, CompletionMethod.default)
    theirs, _ = _chamfer(case, CompletionMethod.diffusion)
    assert ours <= 1.05 * theirs
    assert topology_metrics(result.mesh.vertices, result.mesh.faces)["components"] == 1


def test_sigma_is_zero_where_observed_and_grows_into_the_band():
    from benchmarks import ablation_cases as ac

    case = _band_case(ac.Spec("ridge", tuple((k, float(v)) for k, v in RIDGE.items())))
    result = complete_surface(case.depth, case.calib, CompletionMethod.terrain, PARAMS, CLOUD)
    sigma, mesh = result.sigma, result.mesh
    assert sigma is not None and sigma.shape == mesh.observed.shape and sigma.dtype == np.float64
    assert np.isfinite(sigma).all() and (sigma >= 0).all()
    u = mesh.vertices[:, 0] / mesh.vertices[:, 2] * case.calib.fx + case.calib.cx
    visible = u < (2.0 / 3.0) * case.calib.width - 4
    assert np.all(sigma[visible] == 0.0)
    # Growing with the distance from the data: the band's far edge is less certain than its near edge.
    edge = (2.0 / 3.0) * case.calib.width
    bins = [(edge + 1, edge + 10), (edge + 10, edge + 40), (edge + 150, case.calib.width)]
    means = [sigma[(u > lo) & (u < hi)].mean() for lo, hi in bins]
    assert 0 < means[0] < means[1] < means[2]


def test_study_methods_carry_no_sigma(plane_case):
    _, depth = plane_case
    assert complete_surface(depth, CALIB, CompletionMethod.diffusion, PARAMS, CLOUD).sigma is None


# --- failure mode of a trend interpolation: a scarp crossing a large interior hole

#: Family case step/hole#7 (held-out seeds): a 0.31 m scarp on a tilted slope runs straight
#: through a hole of radius 0.33 H.  The thin plate bent it into a ramp (1.13 × diffusion's
#: Chamfer); the strike-following fill, chosen on the held-out rim, continues it straight.
SCARP = {"height": 0.30594, "width": 0.09296, "offset": 0.48717, "theta": 0.72876, "tx": 0.14251, "ty": 0.11537}
BIG_HOLE = {"cu": 0.69326, "cv": 0.47037, "radius": 0.33214}


def test_scarp_across_interior_hole_is_not_bent():
    from benchmarks import ablation_cases as ac

    case = ac.make_case(
        ac.Spec("step", tuple((k, float(v)) for k, v in SCARP.items())),
        ac.Spec("hole", tuple((k, float(v)) for k, v in BIG_HOLE.items())),
    )
    ours, result = _chamfer(case, CompletionMethod.default)
    theirs, _ = _chamfer(case, CompletionMethod.diffusion)
    assert ours <= 1.05 * theirs
    assert topology_metrics(result.mesh.vertices, result.mesh.faces)["components"] == 1


def test_strike_fill_continues_a_straight_scarp_exactly():
    from services.worker.pipeline.completion.anisotropic import anisotropic_fill, strike_weights

    rows, cols = 40, 50
    ii, jj = np.mgrid[0:rows, 0:cols].astype(np.float64)
    values = np.tanh((ii - 20.0) / 3.0)  # constant along the columns: the strike runs along them
    region = np.hypot(ii - 20, jj - 25) < 10
    observed = ~region
    owner = region.astype(np.int64)
    weights = strike_weights(values, observed, np.where(observed & (np.hypot(ii - 20, jj - 25) < 16), 1, 0), 1)
    np.testing.assert_allclose(weights[1], [0.0, 1.0, 0.0, 0.0], atol=1e-9)
    filled = anisotropic_fill(values, observed, region, owner, weights)
    assert np.abs(filled - values)[region].max() < 1e-3
    # Isotropic relief keeps the harmonic (isotropic) weights.
    bowl = (ii - 20.0) ** 2 + (jj - 25.0) ** 2
    iso = strike_weights(bowl, observed, np.where(observed & (np.hypot(ii - 20, jj - 25) < 16), 1, 0), 1)
    assert iso[1][0] == pytest.approx(iso[1][1], rel=0.05) and iso[1][2] + iso[1][3] < 0.05


def test_feature_far_edge_of_an_oblique_view_stays_on_the_ground() -> None:
    # Ground seen obliquely: inverse depth falls linearly towards the horizon (top rows), with a
    # little relief.  The unknown band beyond the far edge must continue the ground, not hold the
    # last range (constant inverse depth), which stands up as a wall in the print.
    from services.worker.pipeline.completion.fills import blend_fills

    rows, cols = np.mgrid[0:60, 0:80].astype(float)
    plane = 0.05 + 0.008 * rows  # 1/m: far (small) at the top
    relief = 0.0005 * np.sin(cols / 4.0) * np.cos(rows / 5.0)
    w = plane + relief
    observed = rows >= 25
    region = ~observed
    filled, _, _ = blend_fills(w, plane, observed, region, tension_cells=40.0, plane_is_ground=True)
    spread = np.abs(relief[observed]).max()
    assert np.abs(filled - plane)[region].max() <= 1.5 * spread


def test_feature_plane_tilt_tells_a_rover_view_from_a_frontal_one() -> None:
    from services.worker.pipeline.completion.terrain import plane_tilt_deg

    calib = STUDY_CALIBRATION
    assert plane_tilt_deg(np.array([0.0, 0.0, 0.5]), calib) == pytest.approx(0.0)
    # Level ground 1.9 m below a camera pitched 33° down (a Navcam): 57° from the optical axis.
    pitch, height = np.radians(33.0), 1.9
    normal = np.array([0.0, -np.cos(pitch), np.sin(pitch)]) / height  # n·X = 1 on the ground, image y down
    a, b = normal[0] / calib.fx, normal[1] / calib.fy
    c = normal[2] - a * calib.cx - b * calib.cy
    assert plane_tilt_deg(np.array([a, b, c]), calib) == pytest.approx(57.0, abs=0.01)


@pytest.mark.parametrize("seed", range(3))
def test_grid_laplacian_is_degree_minus_adjacency_on_the_rows_asked_for(seed: int) -> None:
    from services.worker.pipeline.completion.fills import grid_laplacian

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 12)), int(rng.integers(1, 12)))
    active = rng.random(shape) < 0.7
    rows, cols = shape
    dense = np.zeros((rows * cols, rows * cols))
    for r in range(rows):
        for c in range(cols):
            for dr, dc in ((0, 1), (1, 0)):
                if r + dr < rows and c + dc < cols and active[r, c] and active[r + dr, c + dc]:
                    a, b = r * cols + c, (r + dr) * cols + c + dc
                    dense[a, b] = dense[b, a] = -1.0
                    dense[a, a] += 1.0
                    dense[b, b] += 1.0
    full = grid_laplacian(active)
    np.testing.assert_array_equal(full.toarray(), dense)
    assert full.has_canonical_format and full.nnz == np.count_nonzero(dense)
    wanted = rng.random(shape) < 0.5
    part = grid_laplacian(active, rows=wanted).toarray()
    np.testing.assert_array_equal(part[wanted.ravel()], dense[wanted.ravel()])
    assert not part[~wanted.ravel()].any()
