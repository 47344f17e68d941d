"""Every numerical knob of the pipeline, in one frozen model, each default with its reason.

Stages take the sub-model they need as an explicit argument; nothing reads globals.  What a
user may set (print size, base, exaggeration, voxel resolution, depth range) is owned by
``shared.schemas.JobOptions``: the fields here that mirror it take its default and bounds
(:func:`_job_option`), so a stage called directly behaves as a job with default options.
Deployment limits (pixel counts) live in ``shared.config.Settings`` only and reach the
pipeline as arguments built by the worker layer.
"""

from __future__ import annotations

import copy
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.worker.pipeline.params_mosaic import MosaicParams
from shared.schemas import Footprint, JobOptions


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


def _job_option(name: str) -> Any:
    """Return a field with ``JobOptions.<name>``'s default, bounds and description (stated there once)."""
    info = copy.copy(JobOptions.model_fields[name])
    info.description = f"JobOptions.{name}: {info.description}"
    return info


class InputParams(_Frozen):
    """Texture checks on the prepared pair (pixel limits are deployment settings, passed in)."""

    min_texture_std: float = Field(
        2.0 / 255.0,
        description="Grey-level std (0..1) below which a pair is rejected as textureless: under 2 levels of 8-bit "
        "noise no matcher finds correspondences.",
    )
    gradient_threshold: float = Field(
        2.0 / 255.0,
        description="Neighbour grey difference (0..1) that counts as texture: 2 levels is above 8-bit "
        "quantisation and typical sensor noise after JPEG.",
    )
    min_gradient_fraction: float = Field(
        0.01,
        description="Reject a pair when under 1 % of pixels are textured: a step edge or smooth ramp has "
        "high contrast but nothing a matcher can lock onto.",
    )


class StereoParams(_Frozen):
    """Semi-global matching (the study's settings as defaults)."""

    block_size: int = Field(7, description="Study: block 7 — odd, big enough for Navcam noise.")
    num_disparities: int = Field(96, description="Study: 96; used when no calibration/depth range bounds it.")
    min_disparity: int = Field(0, description="Rectified pairs with d = xL − xR ≥ 0.")
    uniqueness_ratio: int = Field(10, description="Study: 10 (OpenCV's recommended 5–15).")
    speckle_window: int = Field(150, description="Study: 150 px speckle window.")
    speckle_range: int = Field(2, description="Study: range 2 (×16 internally).")
    p1_factor: int = Field(8, description="Study: P1 = 8·3·b² (OpenCV's documented choice for 3 channels).")
    p2_factor: int = Field(32, description="Study: P2 = 32·3·b²; P2 > P1 penalises big jumps more.")
    disp12_max_diff: int = Field(1, description="Study: 1 px left-right tolerance inside SGBM.")
    prefilter_cap: int = Field(63, description="Study: 63, the maximum, keeps most gradient information.")
    wls_lambda: float = Field(8000.0, description="Study: λ = 8000, OpenCV's recommended WLS smoothness.")
    wls_sigma_color: float = Field(1.5, description="Study: σ_color = 1.5; edge-awareness of WLS.")
    wls_min_confidence: float = Field(
        0.0,
        description="WLS output is kept everywhere the study kept it (disparity > 0); raise to mask "
        "low-confidence pixels.",
    )
    # --- sgbm-refined (ours) ---
    refined_block_size: int = Field(
        3,
        description="Block 3 keeps thin structures and edges; SGM supplies the smoothness (Middlebury 15-scene "
        "both-valid MAE 1.05 px at 3 vs 1.16 at 5 and 1.28 at 7).",
    )
    refined_p1_factor: int = Field(
        4,
        description="P1 = 4·b² on single-channel grey, half OpenCV's 8·cn·b²: on Middlebury 2 gives MAE 1.07 px, "
        "8 gives 1.03 px but 0.8 % fewer valid pixels.",
    )
    refined_p2_factor: int = Field(
        16,
        description="P2 = 16·b²: a weaker jump penalty keeps depth edges sharp (Middlebury MAE 1.05 px at 16, "
        "1.10 at 24, 1.13 at 32, valid fraction equal).",
    )
    refined_uniqueness_ratio: int = Field(
        10, description="As the study: 5 adds 0.9 % valid pixels for +0.05 px MAE, 15 the reverse (Middlebury)."
    )
    refined_lr_tolerance: float = Field(
        1.0,
        description="Left-right check tolerance, pixels, against a full right-view match: it removes 2 % of "
        "the pixels, the occluded and mismatched ones (Middlebury MAE before filling 0.93 → 0.81 px).",
    )
    refined_fill_max_gap: int = Field(
        16,
        description="Largest horizontal gap (px) filled along scanlines after the LR check, with the farther "
        "(smaller) of the two end disparities, since such gaps are mostly occlusions of the background. "
        "Middlebury valid / MAE: no fill 0.81 / 0.81 px, 8 px 0.85 / 0.93, 16 px 0.87 / 1.05, 32 px "
        "0.91 / 1.24; 0 = no fill.",
    )
    refined_pad_left: bool = Field(
        True,
        description="Pad both images on the left by the search range (reflected) so the leftmost "
        "num_disparities columns, which OpenCV leaves invalid, get matched (Middlebury valid 0.73 → 0.87 "
        "at equal accuracy); the left-right check removes what cannot match.",
    )
    refined_median_size: int = Field(
        5,
        description="Median window (3 or 5; ≤ 1 = off) over the valid disparities after filling: removes "
        "isolated sub-pixel noise of the small block (Middlebury MAE 1.048 → 1.030 px, Bad-1 0.110 → 0.106).",
    )
    range_probe_width: int = Field(
        320,
        description="Coarse probe width for measuring a scene's disparity range: 320 px keeps the probe "
        "under 5 % of the full match while resolving the range to a few pixels.",
    )
    range_percentile: float = Field(
        99.5, description="Probe disparity percentile taken as the nearest surface: ignores 0.5 % outliers."
    )
    range_min_fraction: float = Field(
        0.05, description="Below 5 % consistent probe matches the range is not trusted; the full bound is used."
    )
    disparity_margin: float = Field(
        1.15, description="Search 15 % beyond the largest expected disparity so near points are not clipped."
    )
    # --- per-pixel disparity uncertainty (stereo_sigma) ---
    sigma_window: int = Field(
        5,
        description="Window side (px) of the SSD cost curvature and the plane-fit dispersion: 5 × 5 has 22 "
        "degrees of freedom for the plane, yet spans a depth edge by only 2 px.",
    )
    sigma_floor_px: float = Field(
        0.1,
        description="Smallest σ_d, pixels: sub-pixel interpolation locks towards whole pixels by ~0.1 px "
        "however strong the texture (synthetic Mars scene: refined-SGBM median error 0.10 px).",
    )
    sigma_curvature_scale: float = Field(
        1.5,
        description="Multiplier on the Cramér–Rao σ of the SSD curvature: SGM's smoothing and the 1/16 px "
        "output grid make real errors larger than the bound (synthetic scenes: 97-99 % within 2σ at 1.5).",
    )
    sigma_max_px: float = Field(
        4.0,
        description="Largest σ_d, pixels, also given where the cost has no minimum at the match: beyond "
        "~4 px the match says little more than 'somewhere on this ray'.",
    )


class CloudParams(_Frozen):
    """Depth, back-projection and clean-up (the study's values)."""

    depth_min_m: float = _job_option("depth_min_m")
    depth_max_m: float = _job_option("depth_max_m")
    stride: int = Field(2, description="Study: pixel stride 2 (a quarter of the pixels, ample for 30k points).")
    voxel_fraction: float = Field(0.006, description="Study: voxel down-sample at 0.006 × bbox diagonal.")
    outlier_neighbors: int = Field(20, description="Study: statistical outliers over 20 neighbours.")
    outlier_std_ratio: float = Field(2.0, description="Study: 2.0 σ.")
    max_points: int = Field(30_000, description="Study: cap 30 000 points (bounds alpha/Poisson time).")
    seed: int = Field(0, description="Fixed seed: the same input gives the same cloud.")
    min_points: int = Field(
        32, description="Fewer points cannot support the 20-neighbour outlier statistics or any surface."
    )


class CompletionParams(_Frozen):
    """Completion strategies (the study's values for its four methods)."""

    alpha_fraction: float = Field(0.02, description="Study: α = 0.02 × bbox diagonal.")
    crop_margin: float = Field(0.15, description="Study: crop to the input bbox grown by 15 % per axis.")
    normal_radius_fraction: float = Field(0.04, description="Study: normals in radius 0.04 × diag.")
    normal_max_nn: int = Field(30, description="Study: at most 30 neighbours for normals.")
    poisson_depth: int = Field(7, description="Study: octree depth 7.")
    poisson_scale: float = Field(1.2, description="Study: scale 1.2.")
    poisson_density_quantile: float = Field(0.02, description="Study: drop vertices below the 2 % density quantile.")
    diffusion_rows: int = Field(96, description="Study: depth sampled to a 96-row grid.")
    diffusion_sweeps: int = Field(250, description="Study: 250 four-neighbour diffusion sweeps.")
    diffusion_blurs: int = Field(12, description="Study: 12 box blurs.")
    diffusion_noise_fraction: float = Field(0.015, description="Study: noise 1.5 % of the 5–95 % depth range.")
    diffusion_max_span_m: float = Field(0.25, description="Study: drop triangles spanning > max(0.25 m, 8 %).")
    diffusion_max_span_fraction: float = Field(0.08, description="Study: 8 % of the 5–95 % depth range.")
    observed_tau_fraction: float = Field(
        0.01, description="A vertex is 'observed' within τ = 1 % of the bbox diagonal of a visible point."
    )
    seed: int = Field(0, description="Fixed seed for the diffusion noise (the study's fixed-seed noise).")
    # --- terrain (ours) ---
    terrain_stride: int = Field(
        2, description="Grid step in pixels: the study's back-projection stride, so observed detail is kept."
    )
    terrain_tension_cells: float = Field(
        64.0,
        description="Tension length ℓ (grid cells, 128 px at stride 2) of the trend fill: within ~ℓ of the rim a "
        "hole is bridged like a thin plate (slopes continue), farther it relaxes to the fitted plane. 64 scored "
        "best of 6/24/64/1000 on the former ablation cases. It also caps the estimated slope correlation length λ that "
        "blends the trend into the slope-free conservative fill (λ itself is measured per depth map, no knob).",
    )
    terrain_max_extrapolation: float = Field(
        0.4,
        description="Unknown regions open to the image border are filled up to this fraction of the image "
        "diagonal from an observed pixel; farther is beyond what the observations constrain. 0.4 reaches across "
        "an edge band of 45 % of a 4:3 frame's width (0.36 of its diagonal): the fill there is the slope-free "
        "conservative continuation and carries its growing σ, so it no longer needs a tighter bound.",
    )
    terrain_max_extrapolation_past_cut: float = Field(
        0.0,
        ge=0.0,
        description="terrain_max_extrapolation for a depth map cut at the print tolerance (camera models, no "
        "depth_max_m): past the cut lies ground the print cannot show, so holes are filled but nothing is "
        "extrapolated into it. On sol 395 even 8 cells into the cut's ragged fringe took the fill from 5 s to 107 s.",
    )
    terrain_ground_tilt_deg: float = Field(
        45.0,
        description="A fitted inverse-depth plane tilted more than this from facing the camera is taken as the "
        "ground seen obliquely (a rover's view), and the conservative fill is kept within the observed relief "
        "about it; nearer frontal, a tilted fit is as likely relief (a step) as ground, and the fill holds its "
        "range. 45° is where a fill held at one range starts rising faster than it runs over that ground: a wall.",
    )
    terrain_max_depth_ratio: float = Field(
        1.5,
        description="Cut triangles whose far/near depth ratio exceeds this: a 50 % jump between adjacent "
        "grid cells (2 px) is an occlusion boundary, not a surface.",
    )


class PrintParams(_Frozen):
    """Printable-solid construction."""

    voxel_resolution: int = _job_option("voxel_resolution")
    solid_grid_cells: int = Field(
        320, description="Solid route: height-grid cells along the longest side (0.375 mm at 120 mm, a 0.4 mm nozzle)."
    )
    print_size_mm: float = _job_option("print_size_mm")
    base_thickness_mm: float = _job_option("base_thickness_mm")
    vertical_exaggeration: float = _job_option("vertical_exaggeration")
    footprint: Footprint = _job_option("footprint")
    ground_iterations: int = Field(
        10, description="Reweighted plane-fit rounds for the ground frame: rocks and strays lose weight in < 10."
    )
    ground_cauchy_scale: float = Field(
        2.385, description="Cauchy weight scale in robust σ (1.4826·MAD): 95 % efficiency on Gaussian relief."
    )
    solid_edge_coverage: float = Field(
        0.1,
        description="Solid route: trim footprint-rectangle edge rows/columns whose surface coverage is below 10 % "
        "(stray fragments, wedge tips); the near edge of an oblique view keeps ≥ 15 % of the far width.",
    )
    footprint_smooth_cells: int = Field(
        3,
        ge=0,
        description="Footprint `measured`: the outline is opened then closed by a disc of 3 grid cells (about "
        "1.1 mm at 320 cells over 120 mm), so strays, one-cell spurs and notches finer than a 0.4 mm nozzle's "
        "few wall lines go; 0 follows the measured cells exactly.",
    )
    footprint_bay_radius_cells: int = Field(
        6,
        ge=1,
        description="Footprint `measured`: unmeasured ground the outline's closing cut off from the outside is "
        "given back when it holds a disc of 6 cells (2.25 mm at 320 cells over 120 mm, twice the closing's): the "
        "closing bridges gaps, and a bay that wide behind a narrow mouth (a rock's range shadow at the data's "
        "edge) would otherwise print as inferred fill; walls follow the bay instead (concave outlines print).",
    )
    footprint_min_measured: float = Field(
        0.9,
        gt=0,
        le=1,
        description="Footprints `rectangle` and `disc`: the shape must be >= 90 % measured (issue 13: a rover "
        "tile's top was 42 % inferred fill; at 10 % fill the print reads as measurement).",
    )
    footprint_min_piece_share: float = Field(
        0.1,
        gt=0,
        le=1,
        description="Footprint `measured`: print every measured piece of >= 10 % of the largest piece's area "
        "(two fused pairs that do not overlap are two pieces of similar size); smaller specks are strays.",
    )
    footprint_bridge_width: float = Field(
        0.04,
        gt=0,
        le=1,
        description="Footprint `measured`, several pieces: the plinth strips joining them are 4 % of the pieces' "
        "longest span wide (4.8 mm at 120 mm: a dozen 0.4 mm wall lines, stiff enough to hold the pieces).",
    )
    voxel_sample_spacing: float = Field(
        0.5, description="Voxel route: surface samples every half voxel, so every voxel a triangle crosses is hit."
    )
    voxel_dilation: int = Field(
        1, description="Voxel route: 1-voxel dilation closes diagonal gaps so sheets and shells stay closed."
    )
    voxel_erode_filled: bool = Field(
        True,
        description="Voxel route: erode back by the dilation around filled cavities (a closing, ⊇ the surface "
        "voxels), so closed solids keep their volume; open sheets keep the dilated, pin-hole-free thickness.",
    )


class MetricsParams(_Frozen):
    """Evaluation protocol (the study's appendix)."""

    samples: int = Field(5000, description="Study: 5 000 points sampled on the mesh.")
    tau_fraction: float = Field(0.01, description="Study: τ = 0.01 × reference bbox diagonal.")
    bad_thresholds: tuple[float, ...] = Field((1.0, 2.0, 4.0), description="Bad-τ thresholds in px (Middlebury).")
    seed: int = Field(0, description="Fixed sampling seed: metrics are reproducible.")


class SynthParams(_Frozen):
    """Synthetic Mars scenes: stereo rig, procedural terrain, rendering."""

    study_height_m: float = Field(
        1.5,
        description="Study rig 1.5 m up: the bottom row meets ground at z ≈ 1.5 m, ≈ 75 px disparity, "
        "inside the study's 96-px search.",
    )
    navcam_height_m: float = Field(1.9, description="MSL Navcam sits ≈ 1.9 m above the ground on the mast.")
    top_depression_deg: float = Field(
        8.0,
        description="Top image row 8° below the horizon: flat ground within ≈ 11 m (study rig), still "
        "within ≈ 18 m on a 3° down-slope, so no sky in view.",
    )
    mesh_cell_px: float = Field(
        2.5,
        description="Terrain mesh cells span ≤ 2.5 px in the left image: finer than a matcher resolves, "
        "coarse enough to build and ray-cast in well under a second.",
    )
    supersample: int = Field(2, ge=1, le=4, description="2×2 rays per pixel anti-alias edges and texture.")
    relief_amplitude_m: float = Field(
        0.05,
        description="fBm relief per octave at 10 m wavelength: gentle plains like Curiosity's traverses.",
    )
    relief_hurst: float = Field(
        0.9, description="Hurst exponent 0.9: Mars plains are smooth at metre scales (MOLA, HiRISE roughness)."
    )
    slope_max_deg: float = Field(
        3.0, description="Overall slope up to 3°: drivable plains; keeps the top row on ground."
    )
    small_craters: tuple[int, int] = Field(
        (2, 5), description="Small craters (0.15–0.6 m radius) per scene: Mars plains are pocked at every scale."
    )
    rock_density_m2: float = Field(
        5.0,
        description="Rocks ≥ the minimum diameter per m²: ≈ 1.5 % cover plus boulders, a modestly rocky "
        "plain (landing sites range 1–20 %).",
    )
    rock_diameter_m: tuple[float, float] = Field(
        (0.03, 0.5), description="Rock diameters drawn in 3–50 cm; smaller ones are texture (pebbles)."
    )
    rock_size_exponent: float = Field(
        2.5, description="Cumulative N(>D) ∝ D^-2.5: the power law of Mars rock counts (Golombek et al.)."
    )
    boulders: int = Field(3, description="Boulders (30–60 cm) in the near field cast occlusions a matcher must handle.")
    ripple_wavelength_m: tuple[float, float] = Field(
        (0.25, 0.6), description="Aeolian impact ripples seen by rovers: a few decimetres crest to crest."
    )
    ripple_amplitude_m: tuple[float, float] = Field(
        (0.015, 0.035), description="Ripple half-height 1.5–3.5 cm: decimetre ripples stand a few cm tall."
    )
    sun_elevation_deg: tuple[float, float] = Field(
        (22.0, 40.0), description="A low sun (mid-morning/afternoon, when rovers image) shows relief and shadows."
    )
    ambient: float = Field(0.3, description="Diffuse skylight fraction: the dusty Martian sky lights shadows.")
    read_noise_dn: float = Field(0.8, description="Sensor read noise, 8-bit DN: mild, like a compressed Navcam frame.")
    shot_noise_gain: float = Field(0.01, description="Photon noise variance per DN: ≈ 1.4 DN σ at mid grey.")
    sky_dn: int = Field(40, description="Rays that miss the terrain render flat dark grey (and are NaN in the truth).")
    occlusion_tolerance_m: float = Field(
        0.002,
        description="A point is occluded in the right view when terrain lies > 2 mm before it on the ray "
        "(float32 ray casting is exact to ≈ 1 µm; real occluders are centimetres away).",
    )


class LearnedParams(_Frozen):
    """Learned matchers: RAFT-Stereo, PSMNet, MC-CNN + SGM (services/worker/pipeline/learned)."""

    raft_tile_max_pixels: int = Field(
        1_400_000,
        description="RAFT-Stereo runs frames above this in full-width row bands: its correlation volume grows as "
        "H·W², ~0.3 GB at 1.4 MP (the work-size cap), several GB beyond.",
    )
    psmnet_tile_max_pixels: int = Field(
        600_000,
        description="PSMNet bands above this: its 4-D cost volume and hourglasses need ~2 GB at 0.6 MP "
        "(640×480 and the Middlebury quarter sizes run whole).",
    )
    tile_overlap_rows: int = Field(
        64, description="Rows shared and blended by neighbouring bands: two feature cells of context at 1/32."
    )
    psmnet_max_disparity: int = Field(
        192, description="PSMNet cost-volume depth it was trained with (paper: 192); deeper when asked."
    )
    mccnn_max_disparity: int = Field(
        128,
        description="MC-CNN search range when no bound is given: covers the study's median RAFT disparity "
        "(81 px) with margin; cost and SGM time grow linearly with it.",
    )
    mccnn_p1: float = Field(
        0.5,
        description="SGM P1 on MC-CNN-fast costs (−cosine, in [−1, 1]): tuned on 5 Middlebury scenes at ≤ 480 px "
        "(Art, Cones, Adirondack, Piano, Pipes; mean Bad-2 0.072 vs 0.096 with Pandora's 2.3 / 42.3).",
    )
    mccnn_p2: float = Field(4.0, description="SGM P2 on MC-CNN-fast costs (tuned with P1; 8× P1).")
    mccnn_q1: float = Field(3.0, description="Penalties ÷ Q1 where one image has an edge (Pandora: 3).")
    mccnn_q2: float = Field(6.0, description="Penalties ÷ Q1·Q2 where both images have an edge (Pandora: 6).")
    mccnn_edge: float = Field(
        0.03, description="Grey step (0..1 scale) that counts as an edge for the penalties (tuned with P1/P2)."
    )
    mccnn_vertical: float = Field(1.5, description="P1 ÷ V on vertical paths (Pandora's V: 1.5).")
    mccnn_lr_tolerance: float = Field(
        1.0, description="Left-right check: keep pixels whose two disparities agree within 1 px."
    )
    mccnn_median: int = Field(5, description="Median filter size on valid pixels (MC-CNN paper: 5×5).")
    mccnn_speckle_area: int = Field(
        100, description="Connected disparity regions under 100 px are removed as mismatches (speckle filter)."
    )
    mccnn_speckle_range: float = Field(
        2.0, description="Neighbours within 2 px belong to the same speckle region (SGBM uses 2 as well)."
    )


class RectifyParams(_Frozen):
    """Epipolar rectification of rover frames and its quality measurement."""

    interpolation: Literal["linear", "cubic", "lanczos4"] = Field(
        "linear",
        description="Resampling kernel: bilinear is OpenCV's stereo-rectification default and rings nowhere; "
        "rectification barely changes scale, so sharper kernels gain little.",
    )
    focal_scale: float = Field(
        1.0,
        gt=0,
        description="Rectified focal length ÷ the raw models' mean focal length: 1 keeps the raw centre pixel "
        "scale (no resolution lost or invented); < 1 widens the field for fish-eye Hazcams.",
    )
    measure_residuals: bool = Field(
        True, description="Match features on the rectified pair and report |Δy| (about 1 s per megapixel pair)."
    )
    sift_features: int = Field(
        4000, description="SIFT keypoints per image: thousands of matches make the median |Δy| stable to 0.01 px."
    )
    ratio_test: float = Field(0.75, description="Lowe's ratio test (his paper's 0.75 rejects ~90 % of false matches).")
    ransac_threshold_px: float = Field(
        2.0,
        description="Epipolar (fundamental-matrix) RANSAC threshold rejecting false matches before |Δy| is "
        "measured: 2 px tolerates raw lens distortion, and the fitted F leaves Δy itself unconstrained.",
    )
    min_matches: int = Field(
        20, description="Below 20 inlier matches the residual statistics are reported as unmeasured."
    )
    border_margin_px: int = Field(
        6, description="Keypoints within 6 px of the black no-data border respond to its artificial edge."
    )
    refine_alignment: bool = Field(
        True,
        description="Estimate the right eye's residual pitch, roll and focal scale from feature matches and "
        "re-rectify: per-image models still leave up to ~0.9 px of row offset (0.3 mrad; Mars 2020 sol 60), "
        "nominal models ~2 px.  Yaw stays the models' (it would change disparity, hence depth).",
    )
    max_refinement_mrad: float = Field(
        20.0,
        description="Refuse a refinement above 20 mrad (1.1°): real eyes agree with their models far better, "
        "so a larger estimate means false matches or mismatched images.",
    )
    max_scale_refinement: float = Field(
        0.02,
        description="Refuse a right-eye focal correction above 2 %: nominal MSL Navcam focal lengths differ "
        "from per-camera calibrations by under 1 %.",
    )
    max_axis_angle_deg: float = Field(
        20.0,
        description="Refuse pairs whose central rays diverge by more than 20°: Navcam/Hazcam eyes are "
        "near-parallel, so more means mismatched models or images.",
    )
    seed: int = Field(0, description="Fixed RANSAC seed: the same pair gives the same residuals.")


class PipelineParams(_Frozen):
    """All knobs, grouped by stage."""

    inputs: InputParams = Field(default_factory=InputParams)
    stereo: StereoParams = Field(default_factory=StereoParams)
    cloud: CloudParams = Field(default_factory=CloudParams)
    completion: CompletionParams = Field(default_factory=CompletionParams)
    printing: PrintParams = Field(default_factory=PrintParams)
    metrics: MetricsParams = Field(default_factory=MetricsParams)
    synth: SynthParams = Field(default_factory=SynthParams)
    learned: LearnedParams = Field(default_factory=LearnedParams)
    rectify: RectifyParams = Field(default_factory=RectifyParams)
    mosaic: MosaicParams = Field(default_factory=MosaicParams)


DEFAULT_PARAMS = PipelineParams()
