"""The learning targets of `embody evaluate` (issue: learned mapping), measured on the shipped bundle.

`python -m bench --only evaluation` runs the full evaluation (10,000 latent interpolation trials, all profiles)
into reports/evaluation/ and copies its target table, its correspondence-sweep table (section 7) and its
reachability shares (section 8) here, so the figures live beside the other benchmarks.
"""

from __future__ import annotations

import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(quick: bool = False) -> str:
    import torch

    from app.learning.evaluation.run import evaluate
    from app.learning.sweeps import sweep_table

    torch.set_num_threads(1)
    out = ROOT / "reports" / "evaluation"
    trials = 1000 if quick else 10000
    start = time.perf_counter()
    m = evaluate(ROOT / "models" / "default.safetensors", out, trials=trials, seed=0,
                 command=f"embody evaluate --trials {trials}")
    rows = [f"| {t['name']} | {'>=' if t.get('at_least') else '<='} {t['limit']:g} {t['unit']} | "
            f"{t['measured']:.2f} {t['unit']} | "
            f"{'PASS' if t['passed'] else 'MISS by ' + format(abs(t['measured'] - t['limit']), '.2f')} |"
            for t in m["targets"]]
    sweeps = (m.get("sweeps") or {}).get("reports") or {}
    sweep_lines = ["", "Correspondence sweeps (section 7 of the report; definitions in app/learning/sweeps.py):",
                   "", sweep_table(sweeps)] if sweeps else []
    reach = m.get("reachability") or {}
    reach_lines = ["", "Reachability (section 8 of the report; definitions in app/learning/reachability.py): the "
                   "share of targets whose tool pose some operator angles inside the bundle's input ranges reach.",
                   "", "| set | pipeline | targets | within 1 cm, cosine >= 0.97 | within 1 cm, 10 deg |",
                   "|---|---|---|---|---|",
                   *[f"| {name} | {label} | {r['targets']} | {100 * r['reached_axis']:.1f} % | "
                     f"{100 * r['reached_pose']:.1f} % |"
                     for name, key in (("held-out", "pipelines"), ("wider set", "wide"))
                     for label, r in reach.get(key, {}).items()]] if reach else []
    return "\n".join([
        "## Learned mapping: evaluation targets",
        "",
        f"Command: `python -m bench --only evaluation` (= `embody evaluate --trials {trials}` on "
        f"models/default.safetensors; the full report with figures: reports/evaluation/report.md). "
        f"{time.perf_counter() - start:.0f} s.",
        "",
        "| target | limit | measured | verdict |",
        "|---|---|---|---|",
        *rows,
        *sweep_lines,
        *reach_lines,
    ])
