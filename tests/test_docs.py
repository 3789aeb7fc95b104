"""The docs stay true to the code: the README within its length, every relative link in README.md and docs/
pointing at a file that exists, the generated reference (docs/api.md, docs/configuration.md) equal to what its
generator gives now, no dates or bench/ paths in app/ (figures live in bench/RESULTS.md), and the Docker image
serving the real service."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 150
#: A Markdown link or image: [text](target) / ![alt](target); the target up to a space or the closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
#: What the project's stop hook greps app/ for: a date, or a path into bench/'s results.
STALE = re.compile(r"20[0-9]{2}-[01][0-9]-[0-3][0-9]|bench/")


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_the_readme_is_read_in_five_minutes():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines, at most {README_MAX_LINES}: move " \
        "the depth to docs/"


def relative_links(path: Path) -> list[str]:
    """The relative link targets of a Markdown file (web addresses and in-page anchors left out), outside code."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # a code block's brackets are not links
    out = []
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        out.append(target)
    return out


def test_the_readme_test_command_is_the_one_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    command = ci[next(i for i, line in enumerate(ci) if "quick-start command of README.md, verbatim" in line) + 1]
    assert f"```bash\n{command}\n```" in (ROOT / "README.md").read_text()


def test_relative_links_find_the_link_pattern():
    sample = ROOT / "docs" / "api.md"
    assert "security.md" in relative_links(sample)  # the parser sees a link the page is known to have


@pytest.mark.parametrize("path", _markdown_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_points_at_a_file_that_exists(path):
    missing = []
    for target in relative_links(path):
        file = target.split("#", 1)[0]
        if file and not (path.parent / file).exists():
            missing.append(target)
    assert not missing, f"{path.relative_to(ROOT)} links to what is not there: {missing}"


def test_the_import_order_the_docs_show_is_the_one_the_import_graph_test_holds():
    from tests.test_import_graph import LAYERS

    layers = LAYERS[: next(i for i, layer in enumerate(LAYERS) if "app.main" in layer) + 1]
    names = [", ".join(p.removeprefix("app.") for p in layer if p != "app") for layer in layers]
    order = " <- ".join(names)
    for doc in ("README.md", "docs/architecture.md"):
        assert order in (ROOT / doc).read_text(), f"{doc} should show the import order {order!r}"


def test_the_generated_reference_is_what_its_generator_gives():
    from app.api.docs import generated

    for path, text in generated().items():
        assert path.read_text() == text, (f"{path.relative_to(ROOT)} differs from what `python -m app.api.docs` "
                                          "writes: run it and commit the result")


def test_the_generator_documents_every_route_the_service_serves(tmp_path):
    from app.api.docs import openapi_document, rest_table
    from app.main import create_app
    from tests.live import server_settings

    served = create_app(server_settings(tmp_path)).openapi()
    assert openapi_document()["paths"] == served["paths"]
    table = rest_table(served)
    for path, ops in served["paths"].items():
        for method in ops:
            assert f"`{method.upper()} {path}`" in table


def test_every_setting_is_in_the_configuration_table():
    from app.core.config import Settings

    text = (ROOT / "docs" / "configuration.md").read_text()
    for name in Settings.model_fields:
        assert f"`--{name.replace('_', '-')}`" in text and f"`EMBODY_{name.upper()}`" in text, name


def test_the_settings_table_shows_defaults_not_this_machines_environment(monkeypatch, tmp_path):
    from app.api.docs import configuration_table

    before = configuration_table()
    monkeypatch.setenv("EMBODY_MODELS_DIR", str(tmp_path / "elsewhere"))
    assert configuration_table() == before and "| models/ |" in before


def test_app_holds_no_dates_or_bench_paths():
    """Docstrings and settings say what and why; a figure, the day it was measured and the bench that measures it
    belong in bench/RESULTS.md, where a rerun updates them."""
    found = []
    for path in sorted((ROOT / "app").rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix not in (".stl", ".so", ".pyc"):
            for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                if STALE.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)


def test_the_docker_image_serves_the_real_service_and_compiles_modules_that_exist():
    lines = (ROOT / "Dockerfile").read_text().splitlines()
    cmd = [line for line in lines if line.startswith("CMD ")]
    assert len(cmd) == 1 and '"serve"' in cmd[0] and "--demo" not in cmd[0], cmd
    warm = [line for line in lines if line.startswith("RUN python -c")]
    assert warm, "the image compiles the kernels at build"
    for module in re.findall(r"import ([\w., ]+)", warm[0])[0].split(","):
        assert importlib.util.find_spec(module.strip()) is not None, f"Dockerfile imports {module.strip()}"
