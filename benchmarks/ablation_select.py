"""How ``ablation_cases.STUDY_TERRAINS`` was chosen: score terrain variants, pick the combination nearest the study.

The study publishes its ablation table (paper-notes, "Synthetic ground-truth ablation") but not
the amplitudes and sizes of its four height fields.  This tool draws variants of each kind
(``ablation_cases.draw_terrain`` with seeds ``[999, terrain index, i]``), scores the study's own
three methods (alpha, Poisson, diffusion) on each under the study's three masks, and picks the
one variant per terrain whose 12-case means land nearest the study's table on **all five
metrics** (Chamfer, coverage, novelty, CC, LCC) of all three methods: the combination with the
smallest worst relative error, ties broken by the sum.  A metric the study prints as 0.000 counts
as 10 % off at 0.0005 (the reproduction check's rounding bound).

Run ``python -m benchmarks.ablation_select score --kind step --variants 0-44`` (appends one JSON
line per method × mask to ``--rows``), then ``python -m benchmarks.ablation_select pick`` (reads
every rows file and ranks the combinations; ``cur`` is the variant now in ``STUDY_TERRAINS``,
scored by ``--current``, the study-case rows of ``benchmarks/results/ablation.json``).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import ablation_cases as ac
from benchmarks.ablation import KEYS, RESULTS, STUDY, STUDY_METHODS, ZERO_TOLERANCE, run_case
from shared.schemas import CompletionMethod

ROWS_DIR = Path("out") / "ablation_select"
#: Seed root of the drawn variants (``[VARIANT_SEED, terrain index, i]``).
VARIANT_SEED = 999


def variant(kind: str, i: int) -> ac.Spec:
    """Variant ``i`` of a study terrain kind."""
    return ac.draw_terrain(kind, np.random.default_rng([VARIANT_SEED, ac.TERRAINS.index(kind), i]))


def score(kind: str, variants: list[int], rows_path: Path) -> None:
    """Score alpha, Poisson and diffusion on every study mask for each variant; append JSON lines."""
    methods = tuple(CompletionMethod(m) for m in STUDY_METHODS)
    rows_path.parent.mkdir(parents=True, exist_ok=True)
    with rows_path.open("a") as out:
        for i in variants:
            terrain = variant(kind, i)
            for mask in ac.MASKS:
                for r in run_case(f"{kind}/{mask}", terrain, ac.STUDY_MASKS[mask], methods)[1:]:
                    out.write(json.dumps({"i": i, "kind": kind, "mask": mask, "method": r["method"],
                                          "terrain": terrain.as_dict(), **{k: r[k] for k in KEYS}}) + "\n")
            print(f"{kind} variant {i} scored", flush=True)


def _sums(per_case: dict[tuple[str, str], list[float]]) -> np.ndarray:
    """(15,) sums over the three masks of the five metrics of the three methods."""
    return np.array([np.sum([per_case[(m, mask)] for mask in ac.MASKS], axis=0) for m in STUDY_METHODS]).ravel()


def pick(rows_files: list[Path], current: Path, top: int) -> list[dict[str, Any]]:
    """Rank every combination of one scored variant per terrain by its distance to the study's table."""
    options: dict[str, dict[Any, dict[tuple[str, str], list[float]]]] = defaultdict(lambda: defaultdict(dict))
    for r in json.loads(current.read_text())["cases"]:
        if r["method"] in STUDY_METHODS:
            kind, mask = r["case"].split("/")
            options[kind]["cur"][(r["method"], mask)] = [r[k] for k in KEYS]
    for path in rows_files:
        for line in path.read_text().splitlines():
            r = json.loads(line)
            options[r["terrain"]["kind"]][r["i"]][(r["method"], r["mask"])] = [r[k] for k in KEYS]
    labels = [[i for i, v in options[k].items() if len(v) == 3 * len(ac.MASKS)] for k in ac.TERRAINS]
    sums = [np.array([_sums(options[k][i]) for i in ids]) for k, ids in zip(ac.TERRAINS, labels, strict=True)]
    total = sums[0][:, None, None, None] + sums[1][None, :, None, None] + sums[2][None, None, :, None]
    total = (total + sums[3][None, None, None, :]) / (len(ac.TERRAINS) * len(ac.MASKS))
    target = np.array([STUDY[m] for m in STUDY_METHODS]).ravel()
    safe = np.where(target == 0, 1.0, target)
    err = np.where(target == 0, 0.1 * total / ZERO_TOLERANCE, np.abs(total - target) / safe)
    worst, summed = err.max(axis=-1), err.sum(axis=-1)
    ranked = []
    for flat in np.lexsort((summed.ravel(), worst.ravel()))[:top]:
        idx = np.unravel_index(flat, worst.shape)
        ranked.append({
            "variants": {k: labels[j][i] for j, (k, i) in enumerate(zip(ac.TERRAINS, idx, strict=True))},
            "worst_error": float(worst[idx]), "sum_error": float(summed[idx]),
            "means": {m: dict(zip(KEYS, total[idx][5 * j:5 * j + 5].tolist(), strict=True))
                      for j, m in enumerate(STUDY_METHODS)},
        })
    return ranked


def _range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("score", help="score variants of one terrain kind")
    s.add_argument("--kind", choices=ac.TERRAINS, required=True)
    s.add_argument("--variants", type=_range, default=_range("0-26"), help="e.g. 0-44")
    s.add_argument("--rows", type=Path, default=None, help=f"default {ROWS_DIR}/<kind>.jsonl")
    p = sub.add_parser("pick", help="rank the combinations")
    p.add_argument("--rows-dir", type=Path, default=ROWS_DIR)
    p.add_argument("--current", type=Path, default=RESULTS)
    p.add_argument("--top", type=int, default=5)
    args = parser.parse_args(argv)
    if args.cmd == "score":
        score(args.kind, args.variants, args.rows or ROWS_DIR / f"{args.kind}.jsonl")
        return 0
    for rank in pick(sorted(args.rows_dir.glob("*.jsonl")), args.current, args.top):
        print(f"worst {rank['worst_error']:.3f} sum {rank['sum_error']:.3f} variants {rank['variants']}")
        for method, means in rank["means"].items():
            print(f"  {method:10s} " + " ".join(f"{k} {v:.4g}" for k, v in means.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
