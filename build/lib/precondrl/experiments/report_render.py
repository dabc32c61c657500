"""The blocks of ``precondrl report`` and their rendering as one self-contained HTML page and as Markdown.

A report is a list of blocks (:class:`Heading`, :class:`Para`, :class:`Table`, :class:`Image`);
:func:`render_html` embeds every image as a ``data:`` URI (no external resource) and adds a script that marks
the page ready once its images load; :func:`render_markdown` links them from ``img/``.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Block", "Heading", "Image", "Para", "Table", "num", "pct", "render_html", "render_markdown", "slug",
           "steps_text"]


@dataclass


class Table:
    """A table: its header, its rows of text, a caption and per-column classes."""

    head: list[str]
    rows: list[list[str]]
    caption: str = ""
    classes: list[str] = field(default_factory=list)  # per column: "num" right-aligns


@dataclass


class Image:
    """A PNG figure: its file name (without ``.png``), bytes, alt text and caption."""

    name: str
    png: bytes
    alt: str
    caption: str


@dataclass


class Heading:
    """A section heading of a level (2: in the contents) with its anchor."""

    level: int
    text: str
    anchor: str


@dataclass


class Para:
    """A paragraph of plain text (`code` spans are kept)."""

    text: str  # plain text; `code` spans are kept


Block = Table | Image | Heading | Para


def pct(v: Any, digits: int = 1) -> str:
    """A fraction as a percentage with ``digits`` decimals (``-`` when missing)."""
    return "-" if v is None or (isinstance(v, float) and v != v) else f"{100 * v:.{digits}f}"


def num(v: Any, fmt: str) -> str:
    """A number in ``fmt`` (``-`` when missing)."""
    return "-" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)


def steps_text(n: Any) -> str:
    """Env steps as ``1.00M`` / ``250k`` (``-`` when missing)."""
    if n is None or (isinstance(n, float) and n != n):
        return "-"
    if n == 0:
        return "0"
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def slug(text: str) -> str:
    """An HTML anchor of ``text``: lower case, runs of other characters as ``-``."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _inline(text: str) -> str:
    """HTML-escape ``text``, keeping `code` spans and the &ge; entity."""
    parts = re.split(r"(`[^`]+`)", text)
    out = []
    for p in parts:
        if p.startswith("`") and p.endswith("`") and len(p) > 1:
            out.append(f"<code>{html.escape(p[1:-1])}</code>")
        else:
            out.append(html.escape(p).replace("&amp;ge;", "&ge;"))
    return "".join(out)


_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1500px;
       padding: 0 1.5em; color: #1a202c; line-height: 1.45; }
h1 { border-bottom: 2px solid #2b6cb0; padding-bottom: .3em; }
h2 { border-bottom: 1px solid #cbd5e0; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0 1.5em; font-size: 13px; }
th, td { border: 1px solid #cbd5e0; padding: 3px 7px; vertical-align: top; }
th { background: #edf2f7; text-align: left; }
td.num { text-align: right; white-space: nowrap; }
td.small { font-size: 11px; max-width: 520px; }
td.paper { background: #fffaf0; }
caption { caption-side: bottom; text-align: left; font-size: 12px; color: #4a5568; padding-top: 4px; max-width: 1100px; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #e2e8f0; }
figcaption { font-size: 12px; color: #4a5568; max-width: 1000px; }
code { background: #edf2f7; padding: 0 3px; border-radius: 3px; }
nav ul { columns: 2; }
"""

# The page checks its own images once loaded; a headless browser reads the result from <body>.
_JS = """
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute("data-images", ok + "/" + imgs.length);
  document.body.setAttribute("data-report-ready", ok === imgs.length ? "ok" : "broken-images");
});
"""


def render_html(title: str, blocks: list[Block]) -> str:
    """The self-contained HTML page of ``blocks``: contents, tables, embedded images and the ready check."""
    toc = [b for b in blocks if isinstance(b, Heading) and b.level == 2]
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
           f"<h1>{html.escape(title)}</h1>"]
    first_h2 = True
    for b in blocks:
        if isinstance(b, Heading):
            if b.level == 2 and first_h2:
                out.append("<nav><strong>Contents</strong><ul>"
                           + "".join(f'<li><a href="#{h.anchor}">{html.escape(h.text)}</a></li>' for h in toc)
                           + "</ul></nav>")
                first_h2 = False
            out.append(f'<h{b.level} id="{b.anchor}">{html.escape(b.text)}</h{b.level}>')
        elif isinstance(b, Para):
            out.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, Table):
            cls = b.classes or [""] * len(b.head)
            out.append("<table>")
            if b.caption:
                out.append(f"<caption>{_inline(b.caption)}</caption>")
            out.append("<thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b.head) + "</tr></thead><tbody>")
            for r in b.rows:
                out.append("<tr>" + "".join(
                    f'<td class="{cls[i]}">{_inline(v)}</td>' if i < len(cls) and cls[i] else f"<td>{_inline(v)}</td>"
                    for i, v in enumerate(r)) + "</tr>")
            out.append("</tbody></table>")
        else:
            data = base64.b64encode(b.png).decode("ascii")
            out.append(f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(b.alt)}">'
                       f"<figcaption>{_inline(b.caption)}</figcaption></figure>")
    out += [f"<script>{_JS}</script>", "</body>", "</html>"]
    return "\n".join(out) + "\n"


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("&ge;", ">=").replace("\n", " ")


def render_markdown(title: str, blocks: list[Block]) -> str:
    """The Markdown of ``blocks``, images linked from ``img/NAME.png``."""
    out = [f"# {title}", ""]
    for b in blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Para):
            out += [b.text.replace("&ge;", ">="), ""]
        elif isinstance(b, Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.head) + " |")
            out.append("|" + "|".join("---:" if i < len(b.classes) and "num" in b.classes[i].split() else "---"
                                      for i in range(len(b.head))) + "|")
            out += ["| " + " | ".join(_md_cell(v) for v in r) + " |" for r in b.rows]
            out += ["", f"*{_md_cell(b.caption)}*" if b.caption else "", ""]
        else:
            out += [f"![{b.alt}](img/{b.name}.png)", "", f"*{_md_cell(b.caption)}*", ""]
    return "\n".join(out).rstrip() + "\n"
