"""bench/RESULTS.md is generated from bench/results/: a hand edit to it would vanish at the next benchmark run."""

from pathlib import Path

from bench.__main__ import results_text

ROOT = Path(__file__).resolve().parents[1]


def test_results_md_is_what_the_section_files_build():
    assert (ROOT / "bench" / "RESULTS.md").read_text() == results_text(), (
        "bench/RESULTS.md differs from bench/results/*.md: edit the section (or its .notes.md) there, then "
        "`python -c 'from bench.__main__ import write_results; write_results()'`")


def test_every_section_file_belongs_to_a_benchmark():
    names = {p.stem.removeprefix("bench_") for p in (ROOT / "bench").glob("bench_*.py")}
    for f in (ROOT / "bench" / "results").glob("*.md"):
        assert f.name.removesuffix(".md").removesuffix(".notes") in names, f"{f.name}: no bench/bench_<name>.py"
