"""The tables in README.md and docs/ that come from code: metrics, config fields, command-line flags.

Each sits between two markers in a Markdown file::

    <!-- generated: metrics -->
    ...
    <!-- end generated: metrics -->

``python -m a2cper_dist.research.docs_tables`` rewrites them from the code; ``--check`` only says which
are stale (a test runs the check).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]  # the repository root (this file is a2cper_dist/research/docs_tables.py)
FILES = ["README.md", "docs/*.md"]


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def metrics_table() -> str:
    """Every metric of the run's /metrics endpoint: name as scraped, type, meaning (``metrics.DESCRIPTIONS``)."""
    from a2cper_dist.telemetry.metrics import DESCRIPTIONS

    lines = ["| metric | type | meaning |", "| --- | --- | --- |"]
    for name, (kind, doc) in DESCRIPTIONS.items():
        scraped = f"{name}_total" if kind == "counter" else name
        lines.append(f"| `{scraped}` | {kind} | {_cell(doc)} |")
    return "\n".join(lines)


def config_table() -> str:
    """Every config field: ``section.field``, default, meaning (the docstring under it in ``config.py``)."""
    from a2cper_dist import config

    lines = ["| field | default | meaning |", "| --- | --- | --- |"]
    for section, cls in config.SECTIONS.items():
        docs = config.field_docs(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            lines.append(f"| `{section}.{f.name}` | `{config._plain(default)!r}` | {_cell(docs.get(f.name, ''))} |")
    return "\n".join(lines)


def flags_table(parser: argparse.ArgumentParser) -> str:
    """A command's flags and positional arguments with their help text, as argparse has them."""
    lines = ["| argument | meaning |", "| --- | --- |"]
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if action.option_strings:
            flag = ", ".join(action.option_strings)
            if action.nargs != 0:
                flag += f" {action.metavar or action.dest.upper()}"
        else:
            flag = str(action.metavar or action.dest)
        lines.append(f"| `{_cell(flag)}` | {_cell(action.help or '')} |")
    return "\n".join(lines)


def _launch_flags() -> str:
    from a2cper_dist import launch

    return flags_table(launch.build_parser())


def _evaluate_flags() -> str:
    from a2cper_dist.use import evaluate

    return flags_table(evaluate.build_parser())


def _export_flags() -> str:
    from a2cper_dist.use import export

    return flags_table(export.build_parser())


def _tune_flags() -> str:
    from a2cper_dist.research import tune

    return flags_table(tune.build_parser())


TABLES: dict[str, Callable[[], str]] = {
    "metrics": metrics_table,
    "config": config_table,
    "launch-flags": _launch_flags,
    "evaluate-flags": _evaluate_flags,
    "export-flags": _export_flags,
    "tune-flags": _tune_flags,
}

BLOCK = re.compile(r"(<!-- generated: (?P<name>[a-z-]+) -->\n)(?P<body>.*?)"
                   r"(<!-- end generated: (?P=name) -->)", re.DOTALL)


def render(text: str, source: str = "<text>") -> str:
    """``text`` with every generated block rewritten from the code."""
    def fill(m: re.Match) -> str:
        name = m.group("name")
        if name not in TABLES:
            raise KeyError(f"{source}: unknown generated table {name!r} (known: {', '.join(TABLES)})")
        return f"{m.group(1)}{TABLES[name]()}\n{m.group(4)}"

    return BLOCK.sub(fill, text)


def files(root: Path = REPO) -> list[Path]:
    return sorted({p for pattern in FILES for p in root.glob(pattern)})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m a2cper_dist.research.docs_tables", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 when a table is stale")
    args = p.parse_args(argv)
    stale = []
    for path in files():
        text = path.read_text()
        new = render(text, str(path))
        if new != text:
            stale.append(path)
            if not args.check:
                path.write_text(new)
    for path in stale:
        print(f"{'stale' if args.check else 'rewrote'}: {path.relative_to(REPO)}")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
