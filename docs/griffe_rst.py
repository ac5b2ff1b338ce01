"""A Griffe extension that renders the package's reStructuredText-flavoured
docstrings as Markdown (loaded by mkdocstrings, see ``mkdocs.yml``).

The package's docstrings are Google style with a few reST habits: Sphinx roles
(``:class:`~a.b.C```), ``::`` before literal blocks, reST "simple tables" (rows of
``=`` borders), ``#:`` comments documenting module constants, units in brackets
after a bracketed list (``[phi, theta, psi] [rad]``, a Markdown reference link) and
a few ``Args:``/``Attributes:`` entries that name several fields over several lines.
Python-Markdown shows roles as stray text and reads a ``====`` line as a heading, and
Griffe drops an entry it cannot split into ``name: description``; this extension
rewrites these before the docstrings are parsed. The docstrings in the source stay
as they are.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Any

import griffe

__all__ = ["RstToMarkdown", "rst_to_markdown"]

_ROLE = re.compile(
    r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):"
    r"`(?P<body>[^`]+)`"
)
_BORDER = re.compile(r"^(?P<indent>\s*)=+(?:\s+=+)+\s*$")


def _role(m: re.Match) -> str:
    body = m.group("body").strip()
    text = re.match(r"^(?P<text>.+?)\s*<(?P<target>[^>]+)>$", body)
    if text:
        return f"`{text.group('text')}`"
    if body.startswith("~"):
        body = body[1:].rsplit(".", 1)[-1]
    return f"`{body}`"


def _cells(line: str, spans: list[tuple[int, int]]) -> list[str]:
    """The cells of one line; text running over a column's start (a long first
    cell) moves that split to the next gap of two spaces."""
    cuts = [spans[0][0]]
    for a, _b in spans[1:]:
        cut = max(a, cuts[-1])
        if 0 < cut < len(line) and not line[cut - 1].isspace():
            gap = re.compile(r"\s{2,}").search(line, cut)
            cut = gap.end() if gap else len(line)
        cuts.append(cut)
    cuts.append(len(line))
    return [line[a:b].strip() for a, b in zip(cuts, cuts[1:])]


def _rows(lines: list[str], spans: list[tuple[int, int]]) -> list[list[str]]:
    """Table rows; a line whose first cell is empty continues the row above."""
    rows: list[list[str]] = []
    for line in lines:
        if not line.strip():
            continue
        c = _cells(line, spans)
        if rows and not c[0]:
            rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], c)]
        else:
            rows.append(c)
    return rows


def _md_row(indent: str, cells: list[str]) -> str:
    return indent + "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _tables(text: str) -> str:
    """reST simple tables (top border, header, border, body, bottom border; or
    without the header) to Markdown pipe tables."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = _BORDER.match(lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        border = lines[i]
        spans = [(mm.start(), mm.end()) for mm in re.finditer(r"=+", border)]
        parts: list[list[str]] = [[]]
        j = i + 1
        while j < len(lines) and len(parts) < 3:
            if _BORDER.match(lines[j]):
                parts.append([])
                if len(parts) == 2 and (
                    j + 1 == len(lines) or not lines[j + 1].strip()
                ):
                    j += 1  # border, rows, border: a table without a header
                    parts = [[], parts[0], []]
                    break
            else:
                parts[-1].append(lines[j])
            j += 1
        if len(parts) < 3 or not parts[1]:
            out.append(lines[i])
            i += 1
            continue
        header = _rows(parts[0], spans)
        body = _rows(parts[1], spans)
        ind = m.group("indent")
        head = [" ".join(col) for col in zip(*header)] if header else [""] * len(spans)
        out += ["", _md_row(ind, head), ind + "|" + "---|" * len(spans)]
        out += [_md_row(ind, r) for r in body]
        out.append("")
        i = j
    return "\n".join(out)


def _literal_blocks(text: str) -> str:
    """``text::`` (reST: a literal block follows) to ``text:``."""
    return re.sub(r"(?m)(\S)::$", r"\1:", text)


def _unit_brackets(text: str) -> str:
    """``] [`` outside code spans -> ``] \\[`` (not a reference link)."""
    parts = re.split(r"(`+[^`]*`+)", text)
    return "".join(p if p.startswith("`") else p.replace("] [", "] \\[") for p in parts)


_SECTION = re.compile(
    r"^(?P<indent>\s*)(?P<title>Args|Arguments|Parameters|Attributes|Keyword Args|"
    r"Keyword Arguments|Other Parameters):\s*$"
)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _section_items(body: list[str]) -> list[list[str]] | None:
    """The entries of one section body (lines at the entries' indentation start an
    entry); an entry whose names run over several lines is joined into its first
    line. None when an entry has no ``name: description`` at all."""
    lines = [x for x in body if x.strip()]
    if not lines:
        return []
    ind = _indent(lines[0])
    items: list[list[str]] = []
    for line in body:
        if line.strip() and _indent(line) <= ind:
            items.append([line])
        elif items:
            items[-1].append(line)
    out = []
    for item in items:
        head = item[0]
        if ":" not in head:
            for k in range(1, len(item)):
                if ":" in item[k]:
                    joined = " ".join(x.strip() for x in item[: k + 1])
                    head = " " * ind + joined
                    item = [head] + item[k + 1 :]
                    break
            else:
                return None
        out.append(item)
    return out


def _sections(text: str) -> str:
    """Fix the ``Args:``/``Attributes:`` sections Griffe would drop entries of:
    names over several lines are joined; a section of free text (no
    ``name: description`` entries) becomes a paragraph."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = _SECTION.match(lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        base = len(m.group("indent"))
        j = i + 1
        while j < len(lines) and (not lines[j].strip() or _indent(lines[j]) > base):
            j += 1
        body = lines[i + 1 : j]
        items = _section_items(body)
        if items is None:
            words = " ".join(x.strip() for x in body if x.strip())
            out += [" " * base + f"**{m.group('title')}:** {words}", ""]
        else:
            out.append(lines[i])
            for item in items:
                out += item
        i = j
    return "\n".join(out)


def rst_to_markdown(text: str) -> str:
    """The Markdown rendering of one docstring (roles, ``::``, simple tables, unit
    brackets, multi-line entry names)."""
    text = _tables(_ROLE.sub(_role, text))
    return _sections(_unit_brackets(_literal_blocks(text)))


@functools.cache
def _source_lines(path: str) -> list[str]:
    return Path(path).read_text(encoding="utf-8").splitlines()


def _comment_docstring(obj: griffe.Object) -> str | None:
    """The ``#:`` comment lines right above a module attribute (Sphinx style)."""
    try:
        lines = _source_lines(str(obj.filepath))
    except (OSError, TypeError, ValueError):
        return None
    k = (obj.lineno or 0) - 2
    found: list[str] = []
    while k >= 0 and lines[k].lstrip().startswith("#:"):
        found.insert(0, lines[k].lstrip()[2:].strip())
        k -= 1
    return " ".join(found) if found else None


class RstToMarkdown(griffe.Extension):
    """Rewrite every docstring of the loaded objects with :func:`rst_to_markdown`;
    give module attributes their ``#:`` comment as docstring."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is None and obj.is_attribute and obj.parent is not None:
            if obj.parent.is_module:
                text = _comment_docstring(obj)
                if text:
                    obj.docstring = griffe.Docstring(
                        text, lineno=obj.lineno, parent=obj
                    )
        if obj.docstring is not None:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)
