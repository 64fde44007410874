"""The documentation site builds with warnings as errors, its API reference lists every public name, and the user
pages read as a product (no lab tokens), with a README of at most 200 lines."""

import importlib
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_qtopt

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

# Tokens of the experiment record that user pages must not carry: issue numbers, config version names (a bare v5,
# not an env id such as PandaReach-v3 nor a configuration name such as pickplace_recipe), machine letters
# and dates.
LAB_TOKENS = {
    "issue number": re.compile(r"\bissues? \d+", re.IGNORECASE),
    "config version name": re.compile(r"(?<![\w.\-/])v\d+\b|_v\d+(?:_|\b)"),
    "machine letter": re.compile(r"\bmachines? [A-Z]\b"),
    "date": re.compile(r"\b20\d\d-\d\d-\d\d\b"),
}


def user_pages() -> list[Path]:
    """README.md, the zoo plugin's and every page of docs/ except the lab notes (and the included CHANGELOG)."""
    # zoo_plugin/README.md: its commands are included in the rl-zoo3 guide page
    pages = [ROOT / "README.md", ROOT / "zoo_plugin" / "README.md", *sorted(DOCS.rglob("*.md"))]
    return [page for page in pages if "lab" not in page.relative_to(ROOT).parts and "_build" not in page.parts]


def public_packages() -> list[str]:
    """sb3_qtopt and every subpackage of it that declares ``__all__``."""
    names = ["sb3_qtopt"]
    for info in pkgutil.walk_packages(sb3_qtopt.__path__, prefix="sb3_qtopt."):
        if info.ispkg and hasattr(importlib.import_module(info.name), "__all__"):
            names.append(info.name)
    return names


@pytest.fixture(scope="module")
def built_site(tmp_path_factory) -> Path:
    # Not importorskip: the docs tools are in the tests extra, so a missing sphinx is a failure in CI.
    import myst_parser  # noqa: F401
    import sphinx  # noqa: F401
    import sphinx_rtd_theme  # noqa: F401

    out = tmp_path_factory.mktemp("html")
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, f"sphinx -W failed:\n{result.stdout[-5000:]}\n{result.stderr[-10000:]}"
    return out


def test_docs_build_with_warnings_as_errors(built_site):
    for page in ("index", "installation", "quickstart", "results", "changelog", "guide/qtopt", "developer/index"):
        assert (built_site / f"{page}.html").is_file(), page


def test_api_reference_lists_every_public_name(built_site):
    from sphinx.util.inventory import InventoryFile

    with open(built_site / "objects.inv", "rb") as stream:
        inventory = InventoryFile.load(stream, "", lambda base, uri: uri)
    data = getattr(inventory, "data", inventory)
    documented = {name for entries in data.values() for name in entries}

    missing = [f"sb3_qtopt.{name}" for name in sb3_qtopt.__all__ if f"sb3_qtopt.{name}" not in documented]
    assert not missing, f"not in the API reference: {missing}"
    # A subpackage's name may be documented under another package that exports the same object (its home).
    packages = public_packages()
    assert {"sb3_qtopt.qtopt", "sb3_qtopt.buffers", "sb3_qtopt.hgg"} <= set(packages)
    for package in packages:
        module = importlib.import_module(package)
        for name in module.__all__:
            obj = getattr(module, name)
            homes = [p for p in packages if getattr(importlib.import_module(p), name, None) is obj]
            assert any(f"{home}.{name}" in documented for home in homes), f"{package}.{name} is not in the API reference"


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines"


def test_user_pages_carry_no_lab_tokens():
    pages = user_pages()
    assert ROOT / "README.md" in pages and DOCS / "results.md" in pages
    found = []
    for page in pages:
        for number, line in enumerate(page.read_text().splitlines(), start=1):
            for kind, pattern in LAB_TOKENS.items():
                for match in pattern.finditer(line):
                    found.append(f"{page.relative_to(ROOT)}:{number}: {kind} {match.group()!r}")
    assert not found, "lab tokens in user pages (move the narrative to docs/lab/):\n" + "\n".join(found)


def test_long_pages_have_a_table_of_contents():
    pages = [page for page in DOCS.rglob("*.md") if "_build" not in page.parts and "api" not in page.parts]
    long_pages = [page for page in pages if len(page.read_text().splitlines()) > 40]
    assert DOCS / "results.md" in long_pages
    # {contents} lists the page's sections; a {toctree} lists the pages below it (the index pages)
    missing = [
        str(page.relative_to(ROOT))
        for page in long_pages
        if "```{contents}" not in page.read_text() and "```{toctree}" not in page.read_text()
    ]
    assert not missing, f"long pages without a table of contents ({{contents}} directive): {missing}"


def test_lab_token_patterns():
    # The patterns catch the record's tokens and leave env ids, configuration names and versions alone.
    caught = ["issue 13", "the v19 recipe", "(v5)", "machine E", "2026-12-18", "pickplace_v19_action_penalty"]
    passed = ["PandaReach-v3", "pickplace_recipe", "torch==2.13.0", "panda-gym issue #94", "qtopt/pick-pd-v0"]
    assert all(any(p.search(text) for p in LAB_TOKENS.values()) for text in caught)
    assert not any(p.search(text) for p in LAB_TOKENS.values() for text in passed)
