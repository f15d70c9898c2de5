"""docs/layout.md keeps the rule "any file over about 400 lines needs a reason": every module of
the package over 400 lines is listed, with its reason, in the table of its last section."""

from __future__ import annotations

import re
from pathlib import Path

import ks_cli

PACKAGE = Path(ks_cli.__file__).parent
LAYOUT = PACKAGE.parent / "docs" / "layout.md"
LIMIT = 400


def listed_with_reason(text: str) -> dict[str, str]:
    """``{path: reason}`` of the rows ``| `ks_cli/x.py` | lines | reason |`` of the markdown."""
    rows = re.findall(r"^\|\s*`(ks_cli/[^`]+\.py)`\s*\|\s*\d+\s*\|\s*(.*?)\s*\|\s*$", text, flags=re.M)
    return {path: reason for path, reason in rows}


def long_modules(limit: int = LIMIT) -> dict[str, int]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            out[path.relative_to(PACKAGE.parent).as_posix()] = n
    return out


def test_every_long_module_has_a_reason_in_docs_layout():
    listed = listed_with_reason(LAYOUT.read_text(encoding="utf-8"))
    missing = {p: n for p, n in long_modules().items() if not listed.get(p)}
    assert missing == {}, f"modules over {LIMIT} lines without a reason in docs/layout.md: {missing}"


def test_the_reason_table_is_parsed():
    text = "| file | lines | reason |\n|---|---|---|\n| `ks_cli/a/b.py` | 512 | one idea: the whole B |\n"
    assert listed_with_reason(text) == {"ks_cli/a/b.py": "one idea: the whole B"}
    assert listed_with_reason("| `ks_cli/a/b.py` | 512 |  |\n") == {"ks_cli/a/b.py": ""}
    assert long_modules(limit=10**6) == {}
    assert "ks_cli/cli.py" in long_modules(limit=1)
