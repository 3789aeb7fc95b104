"""Run every benchmark in bench/ and rewrite bench/RESULTS.md.

Each benchmark is a module `bench/bench_<name>.py` with `run(quick: bool) -> str`, which measures (several runs,
median and p99, compared side by side in the same run) and returns a Markdown section. Its section is also kept
in `bench/results/<name>.md`, so one benchmark can be rerun alone: `python -m bench --only dataset`. A rerun
replaces that file; what a person writes about a measurement that must outlive reruns (a probe's figures, a
cause found) goes in `bench/results/<name>.notes.md`, which the bench never writes and RESULTS.md links after
the section. RESULTS.md itself is generated: edit the files under bench/results/, never it.

    python -m bench            # everything (about 40 minutes: the soak alone runs 30)
    python -m bench --quick    # fewer repetitions, for a smoke run
    python -m bench --only inference latency
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy
    import torch

    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}, "
            f"torch {torch.__version__}, {platform.system()} {platform.release()}")


def cpu_times() -> tuple[int, int] | None:
    """(steal, wanted) jiffies of all CPUs since boot (Linux's /proc/stat), None elsewhere: steal is the time a
    virtual machine's CPUs were ready to run but the host ran something else, wanted that plus the time they ran.
    A run with much of it measured a contended host: its figures say more about the neighbours than the code."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if fields[0] != "cpu" or len(fields) < 9:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[1:9])
    return steal, user + nice + system + irq + softirq + steal


def steal_note(before: tuple[int, int] | None, after: tuple[int, int] | None) -> str:
    if before is None or after is None or after[1] <= before[1]:
        return ""
    share = 100 * (after[0] - before[0]) / (after[1] - before[1])
    return f"; of the CPU time the run wanted, the host took {share:.0f} % (steal)"


def discover() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def results_text() -> str:
    """RESULTS.md: each benchmark's latest section (`<name>.md`), and a link to its notes (`<name>.notes.md`:
    the investigations behind it, which stay there)."""
    parts = []
    for name in discover():
        section, notes = RESULTS / f"{name}.md", RESULTS / f"{name}.notes.md"
        if section.exists():
            parts.append(section.read_text().strip()
                         + (f"\n\nNotes: [results/{notes.name}](results/{notes.name})." if notes.exists() else ""))
    return ("# Benchmark results\n\n"
            "Written by `python -m bench` (each section: `python -m bench --only NAME`). Every figure below was "
            "measured by the command its section names, on the machine it names; comparisons were run side by side "
            "in the same run. One section per benchmark, its latest kept run; what was investigated on the way is "
            "in the notes each section links.\n\n" + "\n\n".join(parts) + "\n")


def write_results() -> None:
    (HERE / "RESULTS.md").write_text(results_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--only", nargs="*", default=None, help=f"some of: {', '.join(discover())}")
    args = parser.parse_args(argv)
    names = args.only or discover()
    RESULTS.mkdir(exist_ok=True)
    sys.path.insert(0, str(HERE.parent))
    for name in names:
        module = importlib.import_module(f"bench.bench_{name}")
        print(f"== {name}", flush=True)
        start, cpu_before = time.perf_counter(), cpu_times()
        section = module.run(quick=args.quick)
        stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        footer = (f"\n\n_Measured {stamp} on {machine()}; {time.perf_counter() - start:.0f} s"
                  f"{steal_note(cpu_before, cpu_times())}._\n")
        (RESULTS / f"{name}.md").write_text(section.strip() + footer)
        print(section)
    write_results()
    return 0


if __name__ == "__main__":
    sys.exit(main())
