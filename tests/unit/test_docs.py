"""README.md and docs/: the generated tables agree with the code, and every relative link resolves."""

import ast
import re
from pathlib import Path

import pytest

from a2cper_dist.research import docs_tables
from a2cper_dist.telemetry.metrics import DESCRIPTIONS

REPO = Path(__file__).resolve().parents[2]
PAGES = docs_tables.files(REPO)


def test_the_pages_exist():
    names = {p.relative_to(REPO).as_posix() for p in PAGES}
    assert {"README.md", "docs/results.md", "docs/benchmarks.md", "docs/guarantees.md", "docs/operations.md",
            "docs/algorithms.md", "docs/configuration.md", "docs/using-a-trained-agent.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_generated_tables_agree_with_the_code(page):
    text = page.read_text()
    assert docs_tables.render(text, str(page)) == text, \
        f"{page.relative_to(REPO)} is stale: run python -m a2cper_dist.research.docs_tables"


def test_a_stale_table_is_caught_and_every_metric_is_listed():
    emptied = "<!-- generated: metrics -->\n<!-- end generated: metrics -->"
    filled = docs_tables.render(emptied)
    assert filled != emptied
    for name, (kind, _) in DESCRIPTIONS.items():
        assert f"`{name}_total`" in filled if kind == "counter" else f"`{name}`" in filled
    ops = (REPO / "docs" / "operations.md").read_text()
    assert filled.split("\n", 1)[1] in ops
    with pytest.raises(KeyError, match="unknown generated table"):
        docs_tables.render("<!-- generated: nosuch -->\nx\n<!-- end generated: nosuch -->")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve(page):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" in target:
            continue
        assert (page.parent / target).exists(), f"{page.relative_to(REPO)} links to missing {target}"


def test_the_readme_keeps_the_two_quickstart_commands():
    text = (REPO / "README.md").read_text()
    assert 'pip install -e . && python -m a2cper_dist.launch --workers 2' in text
    assert 'pip install -e ".[test]" && pytest' in text
    assert len(text.splitlines()) < 250


def _names_the_driver_sets() -> set[str]:
    """The keywords of every ``self.metrics.set(...)`` call in ``driver.py``."""
    tree = ast.parse((REPO / "a2cper_dist" / "runtime" / "driver.py").read_text())
    return {kw.arg for node in ast.walk(tree) if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == "set" and ast.unparse(node.func.value) == "self.metrics"
            for kw in node.keywords if kw.arg is not None}


def test_every_metric_the_driver_sets_is_described_and_every_described_one_is_set():
    names = _names_the_driver_sets()
    assert "a2cper_env_steps" in names and "a2cper_learner_skipped_updates" in names  # the parse found the calls
    exported = {n for n in names if n.startswith("a2cper_")}
    assert exported - set(DESCRIPTIONS) == set(), "set by the driver but not in metrics.DESCRIPTIONS"
    # Histograms are fed otherwise: episode returns by observe_returns, update durations by update_seconds.
    assert "update_seconds" in names
    plain = {n for n, (kind, _) in DESCRIPTIONS.items() if kind != "histogram"}
    assert plain - exported == set(), "described in metrics.DESCRIPTIONS but never set by the driver"


def test_the_package_map_names_every_module_in_its_room():
    text = (REPO / "docs" / "algorithms.md").read_text()
    table = text[text.index("## Package map"):]
    rows = [line.split("|") for line in table.splitlines() if line.startswith("| ")]
    rooms: dict[str, set[str]] = {}
    room = ""
    for cells in rows:
        room = cells[1].strip().strip("`").rstrip("/") or room
        rooms.setdefault(room, set()).update(re.findall(r"`([\w.]+\.py)`", cells[2]))
    package = REPO / "a2cper_dist"
    for path in sorted(package.rglob("*.py")):
        if path.name == "__init__.py":
            continue
        rel = path.relative_to(package)
        where = "top" if len(rel.parts) == 1 else rel.parts[0]
        assert path.name in rooms.get(where, set()), f"docs/algorithms.md's package map lacks {rel} (room {where})"


def test_the_command_rewrites_this_repository():
    assert docs_tables.REPO == REPO
