"""Robot trajectory dataset generation: the default 500 trajectories, 1 worker against one per core.

Budget (issue 2): at most 30 s on the 2-core development machine. Each run generates the whole set in memory
(the file write is a few milliseconds more and is left out); every run must give the same content hash.
"""

from __future__ import annotations

import os
import time

import numpy as np

from app.learning.dataset_io import content_hash
from app.learning.robot_dataset import _worker_count, generate_robot_dataset

BUDGET_S = 30.0


def _time(workers: int, repeats: int) -> tuple[list[float], set[str], dict]:
    seconds, hashes, counts = [], set(), {}
    for _ in range(repeats):
        start = time.perf_counter()
        arrays, metadata = generate_robot_dataset(n=500, seed=0, workers=workers, progress=False)
        seconds.append(time.perf_counter() - start)
        hashes.add(content_hash(arrays))
        counts = metadata["counts"]
    return seconds, hashes, counts


def run(quick: bool) -> str:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    repeats = 1 if quick else 3
    cores = _worker_count(0, 500)
    rows, all_hashes = [], set()
    counts: dict = {}
    load_before = os.getloadavg()[0]
    for workers in (1, cores):
        seconds, hashes, counts = _time(workers, repeats)
        all_hashes |= hashes
        s = np.array(seconds)
        rows.append(f"| {workers} | {len(s)} | {np.median(s):.2f} | {np.percentile(s, 99):.2f} | {s.max():.2f} | "
                    f"{'yes' if s.max() <= BUDGET_S else 'NO'} |")
    w = counts["windows"]
    load_after = os.getloadavg()[0]
    same = (f"one content hash over every run: {next(iter(all_hashes))[:16]}" if len(all_hashes) == 1
            else f"HASHES DIFFER between runs: {', '.join(sorted(all_hashes))}")
    return "\n".join([
        "## Robot trajectory dataset",
        "",
        "`python -m bench --only dataset`: `generate_robot_dataset(n=500, seed=0)` (what `embody dataset robot` "
        f"does, minus the file write), {repeats} run(s) per worker count, run side by side.",
        "",
        f"| workers | runs | median (s) | p99 (s) | max (s) | within {BUDGET_S:.0f} s |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"{counts['trajectories']} trajectories, {counts['samples']} samples at 10 Hz, windows "
        f"{w['train']} / {w['val']} / {w['test']} (train / val / test); {same}.",
        "",
        f"Load average (1 min) {load_before:.2f} before, {load_after:.2f} after: the machine is shared, so a "
        "load near the core count means the runs competed with other jobs for the cores.",
    ])
