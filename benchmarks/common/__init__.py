"""Plumbing shared by the benchmark scripts: data folders, stereo pairs, result files, tables.

Every benchmark writes ``benchmarks/results/<name>.json`` through :func:`write_results`
(with the machine's facts and load, so figures measured under load say so) and
``benchmarks/report/`` turns those files into ``docs/BENCHMARKS.md``.  The study's own
figures (``../shared/paper-notes.md``) live in :data:`STUDY` so that every script prints
them beside its own numbers and the report puts them in the same tables.

Modules: ``paths``, ``study`` (the study's figures), ``results`` (result files), ``tables``
(formats and timing), ``pairs`` (stereo pairs), ``matching`` (running a matcher) and ``stack``
(the shipped job knobs of the service benchmarks).  The names are re-exported here, so the
scripts write ``common.write_results`` and the like.
"""

from benchmarks.common.matching import learned_status, match, parse_methods, study_options
from benchmarks.common.pairs import (
    EXAMPLE_PAIR,
    WORK_WIDTH,
    Pair,
    RectifiedWork,
    data_folder,
    load_raw,
    rectified_pair,
    rover_pairs,
    spread,
    study_raw_pair,
    subset,
    synthetic_pairs,
)
from benchmarks.common.paths import CACHE_DIR, RESULTS_DIR, ROOT, SHARED_DATA
from benchmarks.common.results import load_results, machine_facts, write_results
from benchmarks.common.stack import SHIPPED_ENV
from benchmarks.common.study import DEPTH_RANGE, LEARNED_STEREO, STUDY, STUDY_STEREO
from benchmarks.common.tables import downsample, format_cell, format_table, mean_rows, timed

__all__ = [
    "CACHE_DIR",
    "DEPTH_RANGE",
    "EXAMPLE_PAIR",
    "LEARNED_STEREO",
    "RESULTS_DIR",
    "ROOT",
    "SHARED_DATA",
    "SHIPPED_ENV",
    "STUDY",
    "STUDY_STEREO",
    "WORK_WIDTH",
    "Pair",
    "RectifiedWork",
    "data_folder",
    "downsample",
    "format_cell",
    "format_table",
    "learned_status",
    "load_raw",
    "load_results",
    "machine_facts",
    "match",
    "mean_rows",
    "parse_methods",
    "rectified_pair",
    "rover_pairs",
    "spread",
    "study_options",
    "study_raw_pair",
    "subset",
    "synthetic_pairs",
    "timed",
    "write_results",
]
