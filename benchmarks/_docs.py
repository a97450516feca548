"""Replace one ``## Section`` of docs/benchmarks.md with fresh figures (shared by the scripts)."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEAD = "# Benchmarks\n\nEvery figure here is written by the command named in its section.\n\n"


def write_section(title: str, text: str, path: Path = DOC) -> Path:
    """Replace the section that starts with ``title`` (a ``## ...`` line) or append it."""
    doc = path.read_text() if path.exists() else HEAD
    body = text.rstrip() + "\n"
    pattern = re.compile(re.escape(title) + r".*?(?=\n## |\Z)", re.S)
    doc = pattern.sub(lambda _m: body, doc) if title in doc else doc.rstrip() + "\n\n" + body
    path.write_text(doc)
    return path
