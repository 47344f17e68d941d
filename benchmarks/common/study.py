"""The study's own figures and configuration, which every benchmark prints beside its own numbers.

Owns :data:`STUDY` (``../shared/paper-notes.md``: its paper's tables and its published code
run here), the study's matchers (:data:`STUDY_STEREO`) and depth range (:data:`DEPTH_RANGE`).
"""

from __future__ import annotations

from typing import Any

from services.worker.pipeline.params import DEFAULT_PARAMS
from shared.schemas import StereoMethod

__all__ = ["DEPTH_RANGE", "LEARNED_STEREO", "STUDY", "STUDY_STEREO"]

#: The pipeline's (and the study's) depth range, metres.
DEPTH_RANGE = (DEFAULT_PARAMS.cloud.depth_min_m, DEFAULT_PARAMS.cloud.depth_max_m)
#: The study's matchers; every other method is ours or learned.
STUDY_STEREO = (StereoMethod.sgbm, StereoMethod.sgbm_wls)
LEARNED_STEREO = (StereoMethod.mccnn, StereoMethod.psmnet, StereoMethod.raft)

#: The study's figures (../shared/paper-notes.md): "paper" = its tables, "code" = its published
#: code run on our shared data on this machine kind.
STUDY: dict[str, Any] = {
    "middlebury": {
        "paper": {
            "sgbm": {"valid": 0.763, "mae_both_valid": 3.224, "rmse_both_valid": 9.892, "bad_1": 0.182, "bad_4": 0.126},
            "raft": {"valid": 1.000, "mae_both_valid": 0.729, "rmse_both_valid": 3.049, "bad_1": 0.111, "bad_4": 0.031},
        },
        "code": {
            "sgbm": {"valid": 0.739, "mae_both_valid": 2.353, "rmse_both_valid": 6.03, "bad_1": 0.174, "bad_4": 0.105},
            "sgbm-wls": {
                "valid": 0.829,
                "mae_both_valid": 3.525,
                "rmse_both_valid": 7.08,
                "bad_1": 0.353,
                "bad_4": 0.157,
            },
        },
        "code_motorcycle": {"sgbm": {"valid": 0.832, "mae_both_valid": 1.416, "bad_4": 0.063, "seconds": 0.29}},
        "target": {"valid": 0.85, "mae_both_valid": 1.2, "bad_4": 0.06},
    },
    "mars": {
        "paper": {
            "sgbm": {
                "valid_disparity_fraction": 0.560,
                "valid_depth_fraction": 0.524,
                "reprojection_valid_fraction": 0.519,
                "photometric_error": 0.153,
                "edge_alignment": 0.174,
                "median_disparity_px": 44.0,
                "median_depth_m": 1.759,
                "disparity_gradient": 0.098,
            },
            "raft": {
                "valid_disparity_fraction": 0.998,
                "valid_depth_fraction": 0.969,
                "reprojection_valid_fraction": 0.748,
                "photometric_error": 0.166,
                "edge_alignment": 0.130,
                "median_disparity_px": 81.1,
                "median_depth_m": 0.862,
                "disparity_gradient": 0.147,
            },
        },
        "code": {
            "sgbm-wls": {
                "valid_disparity_fraction": 0.455,
                "valid_depth_fraction": 0.366,
                "reprojection_valid_fraction": 0.440,
                "photometric_error": 0.064,
                "edge_alignment": 0.164,
                "median_disparity_px": 26.6,
            },
        },
        "raw_misalignment_px": {"mean": 8.0, "worst": 11.2},
    },
    "completion": {
        "paper": {
            "sgbm": {
                "alpha": (0.0127, 0.904, 0.181, 3300, 6700, 69.5, 0.799),
                "poisson": (0.0553, 0.698, 0.741, 14100, 28100, 21.4, 0.973),
                "diffusion": (0.0592, 0.591, 0.697, 11800, 22100, 35.8, 0.946),
            },
            "raft": {
                "alpha": (0.0089, 0.874, 0.015, 4100, 5600, 893.8, 0.100),
                "poisson": (0.0650, 0.901, 0.605, 9800, 19400, 1.6, 0.996),
                "diffusion": (0.0182, 0.914, 0.149, 12200, 23700, 4.0, 0.988),
            },
        },
        "keys": ("chamfer", "coverage", "novelty", "vertices", "faces", "components", "lcc"),
    },
    "ablation": {
        "paper": {
            "alpha": (0.0579, 0.304, 0.000, 779.6, 0.013),
            "poisson": (0.0370, 0.755, 0.324, 1.0, 1.000),
            "diffusion": (0.0117, 0.840, 0.110, 1.0, 1.000),
        },
        "code": {
            "alpha": (0.0578, 0.304, 0.000, 777.8, None),
            "poisson": (0.0368, 0.758, 0.318, 1.0, None),
            "diffusion": (0.0116, 0.839, 0.109, 1.0, None),
        },
        "truth": (0.0067, 0.966, 0.000, 1.0, 1.000),
        "keys": ("chamfer", "coverage", "novelty", "components", "lcc"),
        "wall_seconds_36_runs": 612.0,
    },
    "printable": {
        "paper": {
            "poisson": {"vertices": 185_700, "faces": 374_400},
            "alpha": {"vertices": 92_100, "faces": 186_100},
            "hybrid": {"vertices": 192_400, "faces": 387_400},
            "diffusion": {"vertices": 95_800, "faces": 193_200},
        },
        "note": "10 scenes each; all single-component and watertight",
    },
    "speed": {
        "job_synthetic_s": 14.9,
        "job_synthetic_printable_s": 12.7,
        "job_mars2020_s": 35.0,
        "job_mars2020_printable_s": 31.7,
        "peak_rss_gb": (0.7, 1.1),
        "ablation_36_runs_s": 612.0,
        "target_job_s": 3.0,
        "target_ablation_s": 30.0,
    },
}
