"""The pieces every fgloc page is made of: Markdown and HTML tables, the stylesheet, embedded
figures. The comparison report and the campaign summary share them, so both look alike."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from typing import Callable

Rows = list[list[str]]

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; } th { background: #f2f2f2; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.failed, ul.failed { color: #b00; }
figure { margin: 1.2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #555; }
p.note { background: #fff8e0; padding: 0.4em 0.8em; border-left: 3px solid #e0b000; }
p.explain { font-size: 0.9em; color: #444; }
td.flag { color: #b00; font-weight: bold; } td.warn { color: #a60; }
nav a { margin-right: 0.8em; font-size: 0.9em; }
"""


@dataclass(frozen=True)
class Figure:
    """One figure of a page: file name, caption and the image's bytes (PNG; JPEG for a ``.jpg`` name)."""

    name: str
    caption: str
    png: bytes


def markdown_table(header: list[str], rows: Rows, text_columns: int = 2) -> str:
    """A Markdown table; the first ``text_columns`` columns left-aligned, the numbers right-aligned."""
    escape = lambda s: s.replace("|", "\\|")  # noqa: E731
    rule = "|" + "|".join("---" if k < text_columns else "---:" for k in range(len(header))) + "|"
    lines = ["| " + " | ".join(escape(h) for h in header) + " |", rule]
    lines += ["| " + " | ".join(escape(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def html_table(header: list[str], rows: Rows, text_columns: int = 2, highlight: Callable[[str], str] | None = None) -> str:
    """The HTML form of :func:`markdown_table` (a cell reading ``failed`` is shown in red;
    ``highlight(cell)`` may name a CSS class of the stylesheet for a cell, e.g. ``flag``)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for k, cell in enumerate(row):
            css = (highlight(cell) if highlight else "") or ("num" if k >= text_columns else ("failed" if cell == "failed" else ""))
            cells.append(f'<td class="{css}">{html.escape(cell)}</td>' if css else f"<td>{html.escape(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def html_head(title: str, script: str | None = None) -> list[str]:
    """The opening of a self-contained page (inline stylesheet and ``script``, no external resource)."""
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{html.escape(title)}</title>",
             f"<style>{CSS}</style>"]
    if script:
        parts.append(f'<script type="text/javascript">{script}</script>')
    return parts + ["</head><body>"]


def html_figure(figure: Figure) -> str:
    """A figure embedded as a data: URI with its caption."""
    data = base64.b64encode(figure.png).decode("ascii")
    mime = "image/jpeg" if figure.name.endswith(".jpg") else "image/png"
    return (f'<figure><img alt="{html.escape(figure.name)}" src="data:{mime};base64,{data}">'
            f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>")
