"""A report's content model (:class:`Report` of :class:`Section` s holding paragraphs,
:class:`Table` s of :class:`Cell` s, :class:`Image` s) and its one HTML writer.

:func:`write_report` writes ``index.html`` (images as base64 ``data:`` URIs, inline CSS,
no script, no external URL; optionally ``report.pdf`` by headless Chromium) into a
temporary folder beside ``DIR`` and renames it to ``DIR`` at the end. The builders that
fill a :class:`Report` from what the commands wrote live in :mod:`viewer.report`.
"""

from __future__ import annotations

import base64
import html
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from twin.errors import DataError

MARKER = ".servotwin-report"
"""File in every report folder; only such a folder is replaced by a new report."""

PAPER_REF = ("Liu, Gan, Luo, Chen, Gao, \"Digital-Twin-Based Real-Time Optimization for a Fractional "
             "Order Controller for Industrial Robots\", Fractal Fract. 2023, 7, 167")


# ----------------------------------------------------------------------------- content model

@dataclass(frozen=True)
class Cell:
    """One table cell: its text and, for a number, where it came from.

    Attributes:
        text: What is printed.
        path: Path of the value in the source JSON (``rows.0.metrics.overshoot_pct``) or None.
        scale: The printed value is the JSON value times this (100 for a share in %).
    """

    text: str
    path: str | None = None
    scale: float = 1.0


@dataclass(frozen=True)
class Table:
    """A table with a caption, a header row and rows of cells."""

    caption: str
    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]


@dataclass(frozen=True)
class Image:
    """A PNG with a caption (``kind``: ``figure`` or ``render``)."""

    caption: str
    png: bytes
    kind: str = "figure"


@dataclass(frozen=True)
class Section:
    """A titled part of the report: paragraphs (str), tables and images, in order."""

    title: str
    items: tuple = ()


@dataclass(frozen=True)
class Report:
    """One report: title, one-line subtitle, sections; ``source`` names the input."""

    title: str
    subtitle: str
    sections: tuple[Section, ...]
    source: str = ""


# ----------------------------------------------------------------------------- HTML

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;max-width:1180px;
color:#1d1d1f;padding:0 1em;line-height:1.45}
h1{font-size:1.6em;margin-bottom:.1em}h2{border-bottom:2px solid #d0d7de;padding-bottom:.2em;margin-top:1.8em}
.sub{color:#57606a;margin-top:0}table{border-collapse:collapse;margin:1em 0;font-size:.92em}
caption{text-align:left;font-weight:600;padding:.3em 0}
th,td{border:1px solid #d0d7de;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f6f8fa}td.n{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #d0d7de}
figure.render{display:inline-block;width:48%;margin:.5%;vertical-align:top}
figcaption{font-size:.85em;color:#57606a}footer{margin-top:3em;font-size:.8em;color:#57606a}
@media print{figure,table{break-inside:avoid}}
"""


def _cell_html(c: Cell, tag: str = "td") -> str:
    attrs = ""
    if c.path is not None:
        attrs = f' class="n" data-json="{html.escape(c.path)}"'
        if c.scale != 1.0:
            attrs += f' data-scale="{c.scale:g}"'
    return f"<{tag}{attrs}>{html.escape(c.text)}</{tag}>"


def _item_html(item) -> str:
    if isinstance(item, str):
        return f"<p>{html.escape(item)}</p>"
    if isinstance(item, Table):
        head = "".join(f"<th>{html.escape(h)}</th>" for h in item.header)
        body = "".join("<tr>" + "".join(_cell_html(c) for c in row) + "</tr>" for row in item.rows)
        return (f"<table><caption>{html.escape(item.caption)}</caption><thead><tr>{head}</tr></thead>"
                f"<tbody>{body}</tbody></table>")
    if isinstance(item, Image):
        data = base64.b64encode(item.png).decode("ascii")
        return (f'<figure class="{item.kind}"><img alt="{html.escape(item.caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(item.caption)}</figcaption></figure>")
    raise TypeError(f"report item of type {type(item).__name__} is not a str, Table or Image")


def to_html(report: Report) -> str:
    """The report as one HTML document (inline CSS, embedded PNGs, no script, no external URL)."""
    from servotwin import __version__

    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(report.title)}</title><style>{CSS}</style></head><body>",
             f"<h1>{html.escape(report.title)}</h1><p class=\"sub\">{html.escape(report.subtitle)}</p>"]
    for sec in report.sections:
        parts.append(f"<section><h2>{html.escape(sec.title)}</h2>")
        parts += [_item_html(it) for it in sec.items]
        parts.append("</section>")
    stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    parts.append(f"<footer>servotwin {html.escape(__version__)}, {stamp}; source: {html.escape(report.source)}. "
                 f"After {html.escape(PAPER_REF)}.</footer></body></html>")
    return "\n".join(parts)


def out_plan(out: str | os.PathLike):
    """The report's output, ``--out DIR``, checked now (:class:`twin.outputs.OutputPlan`).

    ``DIR`` must be new or an earlier report folder (holding :data:`MARKER`, replaced as a
    whole); its parent must exist and take new files.
    """
    from twin.outputs import OutputPlan

    return OutputPlan().folder("--out", out, marker=MARKER, what="servotwin report folder").check()


def check_out_dir(out: Path) -> None:
    """Raise :class:`twin.outputs.OutputError` now if ``out`` cannot take a report."""
    out_plan(out)


def write_pdf(html_path: Path, pdf_path: Path, chromium: str = "/usr/bin/chromium") -> Path:
    """Print ``html_path`` to ``pdf_path`` with headless Chromium (Debian ``chromium``)."""
    import subprocess

    exe = shutil.which(chromium) or shutil.which("chromium")
    if exe is None:
        raise DataError(f"--pdf needs Chromium ({chromium}); install the Debian package chromium or drop --pdf")
    with tempfile.TemporaryDirectory(prefix="servotwin-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-pdf-header-footer",
               f"--user-data-dir={profile}", f"--print-to-pdf={pdf_path}", html_path.resolve().as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0 or not pdf_path.is_file() or pdf_path.stat().st_size == 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise DataError(f"--pdf: Chromium could not print {html_path} ({tail})")
    return pdf_path


def write_report(report: Report, out_dir: str | os.PathLike, *, pdf: bool = False) -> Path:
    """Write ``index.html`` (and ``report.pdf``) into ``out_dir``, atomically.

    Everything is written into a temporary folder beside ``out_dir``, which is renamed
    to ``out_dir`` at the end (:class:`twin.outputs.OutputPlan`); an earlier report in
    ``out_dir`` is replaced, any other existing path is refused.

    Returns:
        The path of ``index.html``.

    Raises:
        OutputError: ``out_dir`` exists and is not a report folder, its parent is missing
            or cannot be written.
        DataError: The PDF cannot be printed.
    """
    plan = out_plan(out_dir)
    with plan.staging() as stage:
        tmp = stage.path("--out")
        index = tmp / "index.html"
        index.write_text(to_html(report), encoding="utf-8")
        (tmp / MARKER).write_text(f"{report.source}\n", encoding="utf-8")
        if pdf:
            write_pdf(index, tmp / "report.pdf")
    return Path(out_dir) / "index.html"


def report_images(html_text: str) -> list[bytes]:
    """The PNGs embedded in a report's HTML (for checks)."""
    import re

    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html_text)]


__all__ = ["Report", "Section", "Table", "Image", "Cell", "to_html", "write_report", "write_pdf", "report_images",
           "check_out_dir", "out_plan", "MARKER", "PAPER_REF"]
