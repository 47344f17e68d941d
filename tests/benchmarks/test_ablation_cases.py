import numpy as np
import pytest

from benchmarks import ablation_cases as ac
from services.worker.pipeline.metrics.completion import completion_metrics
from shared.schemas import STUDY_CALIBRATION

SMALL = STUDY_CALIBRATION.rescaled(320, 240)


@pytest.mark.parametrize("name", ac.MASKS)
def test_study_masks_hide_a_large_part(name):
    mask = ac.occlusion_mask(ac.STUDY_MASKS[name], 480, 640)
    assert mask.shape == (480, 640)
    assert 0.2 < mask.mean() < 0.4


def test_study_band_is_the_right_third():
    mask = ac.occlusion_mask(ac.STUDY_MASKS["band"], 480, 640)
    assert mask[:, -1].all() and not mask[:, 0].any()
    assert abs(mask.mean() - 1 / 3) < 0.01


def test_study_shadow_runs_along_the_diagonal():
    mask = ac.occlusion_mask(ac.STUDY_MASKS["shadow"], 480, 640)
    assert mask[0, 0] and mask[-1, -1] and not mask[0, -1] and not mask[-1, 0]


@pytest.mark.parametrize("side", range(4))
def test_band_sides(side):
    mask = ac.occlusion_mask(ac.Spec("band", (("side", float(side)), ("fraction", 0.25))), 48, 64)
    edge = [mask[:, -1], mask[:, 0], mask[0], mask[-1]][side]
    opposite = [mask[:, 0], mask[:, -1], mask[-1], mask[0]][side]
    assert edge.all() and not opposite.any()
    assert abs(mask.mean() - 0.25) < 0.03


@pytest.mark.parametrize("terrain", ac.TERRAINS)
def test_study_true_depth_is_a_valid_height_field(terrain):
    depth = ac.true_depth(ac.STUDY_TERRAINS[terrain], SMALL)
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    assert np.isfinite(depth).all()
    assert 1.0 < depth.min() and depth.max() < 3.0
    assert np.ptp(depth) > 0.1


def test_unknown_kinds():
    with pytest.raises(ValueError, match="terrain"):
        ac.terrain_height(ac.Spec("dune", ()), np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="mask"):
        ac.occlusion_mask(ac.Spec("blob", ()), 4, 4)
    with pytest.raises(ValueError, match="terrain"):
        ac.draw_terrain("dune", np.random.default_rng(0))


def test_family_is_deterministic_and_covers_every_kind():
    one, again = ac.family_cases(range(2)), ac.family_cases(range(2))
    assert one == again
    assert len(one) == 2 * len(ac.FAMILY_TERRAINS) * len(ac.FAMILY_MASKS)
    assert {t.kind for _, t, _ in one} == set(ac.FAMILY_TERRAINS)
    assert {m.kind for _, _, m in one} == set(ac.FAMILY_MASKS)
    # Adding seeds does not change the cases already there; other seeds draw other parameters.
    assert ac.family_cases([1]) == one[len(one) // 2 :]
    assert one[0][1] != one[len(one) // 2][1]


def test_family_masks_hide_a_real_but_partial_share():
    for name, _, mask in ac.family_cases(range(3)):
        hidden = ac.occlusion_mask(mask, 120, 160).mean()
        assert 0.02 < hidden < 0.6, name
        if mask.kind == "band":
            assert 0.15 <= mask.get("fraction") <= 0.45


@pytest.fixture(scope="module")
def crater_shadow():
    return ac.make_case(ac.STUDY_TERRAINS["crater"], ac.STUDY_MASKS["shadow"], SMALL)


def test_case_layout(crater_shadow):
    case = crater_shadow
    assert case.name == "crater/shadow"
    assert np.isnan(case.depth[case.mask]).all()
    np.testing.assert_array_equal(case.depth[~case.mask], case.depth_true[~case.mask])
    # The reference covers the hidden part too: it spans the full image width.
    u = case.reference[:, 0] / case.reference[:, 2] * SMALL.fx + SMALL.cx
    assert u.max() > 0.95 * SMALL.width


def test_true_surface_scores_the_protocol_floor(crater_shadow):
    case = crater_shadow
    m = completion_metrics(case.surface_vertices, case.surface_faces, case.reference)
    assert m["chamfer"] < 0.009
    assert m["coverage"] > 0.95
    assert m["novelty"] < 0.005
