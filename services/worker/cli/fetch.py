"""``marsprint fetch``: download a rover stereo pair (images, API records, camera models)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.worker.cli.common import output_dir
from shared.config import get_settings
from shared.schemas import RoverCamera, RoverMission


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``fetch`` command."""
    # The schema's enums, not ``sources``: registering every command must not load the HTTP client.
    missions, cameras = [m.value for m in RoverMission], [c.value for c in RoverCamera]
    p = sub.add_parser(
        "fetch",
        help="download a rover stereo pair from NASA's raw-image API",
        description="Find the left and right products of one stereo exposure (sol + spacecraft clock), "
        "download them through the cache and write left.*, right.*, left_model.json, right_model.json, "
        "left_record.json, right_record.json and pair.json. Hosts, base URLs, timeouts and retries "
        "come from the MARSPRINT_* settings.",
    )
    p.add_argument("--mission", required=True, choices=missions, help="msl (Curiosity) or m2020 (Perseverance)")
    p.add_argument("--sol", required=True, type=int, help="mission sol")
    p.add_argument("--sclk", required=True, help="spacecraft clock of the exposure (as in the image id)")
    p.add_argument("--camera", default="navcam", choices=cameras, help="stereo camera pair (default navcam)")
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from services.worker.sources import fetch_stereo_pair

    out = output_dir(args.out)
    pair = fetch_stereo_pair(args.mission, args.sol, args.sclk, args.camera, settings=get_settings(), out_dir=out)
    summary = {
        **pair.ids,
        "left": str(pair.left_path),
        "right": str(pair.right_path),
        "model_type": pair.left_model.kind,
        "approximate_camera_model": pair.approximate_camera_model,
    }
    print(json.dumps(summary))
    return 0
