"""MkDocs hook: ``docs/cli.md``'s reference is generated from clfusion's argparse parser at
every build, so the page cannot drift from the options (``mkdocs.yml`` lists this file under
``hooks``; ``tests/test_docs.py`` checks the output)."""

from __future__ import annotations

import os
from typing import Any

MARKER = "<!-- cli-reference -->"
WIDTH = "100"


def cli_reference() -> str:
    """Markdown: ``clfusion --help``, then each command's ``--help``, as the terminal shows
    them at 100 columns."""
    from clfusion.cli.main import build_parser

    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH  # argparse wraps to the terminal's width
    try:
        parser = build_parser()
        parts = ["## clfusion", "", "```text", parser.format_help().rstrip(), "```", ""]
        for name, command in parser.commands.items():
            parts += [f"## clfusion {name}", "", "```text", command.format_help().rstrip()]
            parts += ["```", ""]
    finally:
        if before is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = before
    return "\n".join(parts)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if MARKER in markdown:
        return markdown.replace(MARKER, cli_reference())
    return markdown
