"""Griffe extension: render cisopt's reST-flavoured Google docstrings as Markdown.

cisopt's docstrings follow the Google style (ruff's pydocstyle, ``convention =
"google"``) with a few reStructuredText habits that Markdown would mangle. The
source stays as it is (``help()`` and IDEs show it); only the documentation
site sees the rewritten text, at load time:

* Sphinx roles (``:class:`~cisopt.x.Y```, ``:func:`f```, ...) become inline
  code (``Y`` for a ``~`` target, the whole target otherwise);
* ``Example:`` becomes ``Examples:``, the Google section griffe renders as
  doctest code (the singular title would be an admonition of plain text);
* a doctest (``>>>``) outside such a section is fenced as ``pycon``;
* reST simple tables (``====  ====`` borders) become Markdown tables;
* a paragraph ending in ``::`` (a reST literal block follows) ends in ``:``, and a
  directive line (``.. math::``) is dropped, its indented body shown as code.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|exc|obj|const|math):`(~?)([^`]+)`")
BORDER = re.compile(r"^(?P<indent>\s*)=+(?: +=+)+\s*$")
SECTION = re.compile(r"^(?P<indent>\s*)Examples?:\s*$")


def _role(m: re.Match) -> str:
    target = m[2].strip()
    if m[1]:
        target = target.rsplit(".", 1)[-1]
    return f"`{target}`"


def _columns(border: str) -> list[tuple[int, int]]:
    return [(m.start(), m.end()) for m in re.finditer(r"=+", border)]


def _cell(line: str, start: int, end: int | None) -> str:
    return (line[start:end] if end is not None else line[start:]).strip()


def _table(lines: list[str], indent: str) -> list[str]:
    """A reST simple table (its lines, borders included) as Markdown table lines."""
    starts = [c[0] for c in _columns(lines[0])]
    bounds = [(s, starts[k + 1] if k + 1 < len(starts) else None) for k, s in enumerate(starts)]
    borders = [k for k, line in enumerate(lines) if BORDER.match(line)]
    header: list[list[str]] = []
    body: list[list[str]] = []
    for k, line in enumerate(lines):
        if k in borders or not line.strip():
            continue
        rows = header if len(borders) == 3 and k < borders[1] else body
        cells = [_cell(line, s, e) for s, e in bounds]
        if rows and not cells[0]:  # continuation of the row above
            rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells, strict=True)]
        else:
            rows.append(cells)
    head = [" ".join(col).strip() for col in zip(*header, strict=True)] if header \
        else [""] * len(starts)

    def row(cells: list[str]) -> str:
        return indent + "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return [row(head), indent + "|" + "---|" * len(starts), *(row(r) for r in body)]


def convert(text: str) -> str:
    """The Markdown form of one docstring."""
    text = ROLE.sub(_role, text)
    lines = text.split("\n")
    out: list[str] = []
    examples_indent: int | None = None
    k = 0
    while k < len(lines):
        line = lines[k]
        stripped = line.strip()
        indent = len(line) - len(line.lstrip())
        if examples_indent is not None and stripped and indent <= examples_indent:
            examples_indent = None
        m = SECTION.match(line)
        if m:
            out.append(f"{m['indent']}Examples:")
            examples_indent = len(m["indent"])
            k += 1
            continue
        b = BORDER.match(line)
        if b:  # a simple table: to its closing border (3 borders with a header, else 2)
            borders, j = [k], k + 1
            while j < len(lines) and len(borders) < 3:
                if BORDER.match(lines[j]):
                    borders.append(j)
                    if len(borders) == 2 and (j + 1 >= len(lines) or not lines[j + 1].strip()):
                        break  # a table without a header closes at its second border
                j += 1
            out += _table(lines[k:borders[-1] + 1], b["indent"])
            k = borders[-1] + 1
            continue
        if stripped.startswith(">>>") and examples_indent is None:
            pad = line[:indent]
            block = []
            while k < len(lines) and lines[k].strip():
                block.append(lines[k][indent:] if lines[k][:indent].isspace() or not indent
                             else lines[k].strip())
                k += 1
            out += [f"{pad}```pycon", *(pad + b for b in block), f"{pad}```"]
            continue
        if stripped.startswith(".. ") and stripped.endswith("::"):
            line = ""  # a directive (``.. math::``): its indented body shows as code
        elif stripped.endswith("::"):
            line = line[: line.rstrip().rfind("::")] + ":"
        out.append(line)
        k += 1
    return "\n".join(out)


class RstToMarkdown(griffe.Extension):
    """Rewrite every docstring as it is loaded (see the module docstring)."""

    def on_instance(self, *, node: Any, obj: griffe.Object, agent: Any, **kwargs: Any) -> None:
        """Convert ``obj``'s docstring in place."""
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value)
