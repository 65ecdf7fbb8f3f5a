"""A self-contained static HTML report: one folder with ``index.html``, figure files and ``summary.json``.

The report opens from disk (no server, no scripts, no external styles). It starts with a few paragraphs and
lists that say what the page shows, then a summary table, then sections; every figure carries a caption that
says what was run (data, method, parameters, seed). Long tables fold (``<details>``): a table of more than
:data:`FOLD_ROWS` rows, or one added with ``fold=True``, shows only its title until opened.
Figures are matplotlib :class:`~matplotlib.figure.Figure` objects built without pyplot (so no global
state and no display); matplotlib is imported only when a figure is saved.

Use :class:`ReportBuilder`::

    rb = ReportBuilder(out_dir, title="uwbswarm demo")
    rb.set_summary(Table(...))
    sec = rb.section("Ranging error", "what this section shows")
    rb.add_figure(sec, fig, "ranging_hist", caption="...")
    rb.add_table(sec, Table(...))
    paths = rb.write(summary={...})
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uwbswarm import __version__
from uwbswarm.errors import ConfigError

if TYPE_CHECKING:
    from matplotlib.figure import Figure as MplFigure

__all__ = [
    "FOLD_ROWS",
    "FigureItem",
    "FoldedTable",
    "ReportBuilder",
    "ReportPaths",
    "Section",
    "Table",
    "format_value",
    "to_jsonable",
]

#: Tables with more rows than this fold by default.
FOLD_ROWS = 12


def format_value(value: object, digits: int = 3) -> str:
    """Format a table cell: floats to ``digits`` decimals, NaN as an en dash, the rest with ``str``."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.{digits}f}"
    return str(value)


@dataclass(frozen=True, slots=True)
class Table:
    """A table for the report (and, through :meth:`as_records`, for JSON).

    Attributes
    ----------
    columns : tuple of str
        Header cells (put units in the header, e.g. ``"mean (m)"``).
    rows : tuple of tuples
        Cell values; floats are rounded to ``digits`` when rendered.
    title, caption : str
    digits : int
    """

    columns: tuple[str, ...]
    rows: tuple[tuple[object, ...], ...]
    title: str = ""
    caption: str = ""
    digits: int = 3

    def __post_init__(self) -> None:
        for i, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ConfigError(
                    f"table {self.title!r}: row {i} has {len(row)} cells; expected {len(self.columns)}"
                )

    def as_records(self) -> list[dict[str, object]]:
        """Rows as dictionaries keyed by column (floats stay floats; NaN becomes None for JSON)."""
        return [dict(zip(self.columns, (_jsonable(v) for v in row), strict=True)) for row in self.rows]

    def to_text(self) -> str:
        """Fixed-width plain text rendering (for the terminal)."""
        cells = [list(self.columns)] + [[format_value(v, self.digits) for v in row] for row in self.rows]
        widths = [max(len(r[j]) for r in cells) for j in range(len(self.columns))]
        lines = []
        for i, r in enumerate(cells):
            padded = (c.rjust(w) if i and _numeric(c) else c.ljust(w) for c, w in zip(r, widths, strict=True))
            lines.append("  ".join(padded))
            if i == 0:
                lines.append("  ".join("-" * w for w in widths))
        out = "\n".join(line.rstrip() for line in lines)
        return f"{self.title}\n{out}" if self.title else out

    def to_html(self) -> str:
        """An HTML ``<table>`` with its title and caption."""
        head = "".join(f"<th>{html.escape(c)}</th>" for c in self.columns)
        body = "".join(
            "<tr>"
            + "".join(
                f"<td class='{'num' if _numeric(format_value(v, self.digits)) else ''}'>"
                f"{html.escape(format_value(v, self.digits))}</td>"
                for v in row
            )
            + "</tr>"
            for row in self.rows
        )
        cap = f"<caption>{html.escape(self.title)}</caption>" if self.title else ""
        note = f"<p class='caption'>{html.escape(self.caption)}</p>" if self.caption else ""
        return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}"


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return text == "–"
    return True


def _jsonable(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return _jsonable(value.item())
    return value


@dataclass(frozen=True, slots=True)
class FigureItem:
    """A saved figure: file name inside the report folder, title and caption; ``folded`` shows only its
    title until the reader opens it (for secondary figures)."""

    filename: str
    title: str
    caption: str
    folded: bool = False


@dataclass(frozen=True, slots=True)
class FoldedTable:
    """A table shown folded (``<details>``): its title and row count until the reader opens it."""

    table: Table

    def to_html(self) -> str:
        """The table inside ``<details>``, its title and row count as the ``<summary>``."""
        t = self.table
        head = html.escape(t.title or "table")
        return f"<details><summary>{head} ({len(t.rows)} rows)</summary>{t.to_html()}</details>"


@dataclass(slots=True)
class Section:
    """A report section: a title, an introduction paragraph and items in order (built by ReportBuilder)."""

    title: str
    intro: str = ""
    items: list[FigureItem | Table | FoldedTable | str] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class ReportPaths:
    """Where :meth:`ReportBuilder.write` put the report."""

    folder: Path
    index: Path
    summary_json: Path
    figures: tuple[Path, ...]


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.7em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:1em 0;font-size:.9em} caption{font-weight:600;text-align:left;
padding:.3em 0} th,td{border:1px solid #ccc;padding:.25em .6em} th{background:#f2f2f2}
td.num{text-align:right;font-variant-numeric:tabular-nums} figure{margin:1.5em 0}
figure img{max-width:100%;border:1px solid #eee}
figcaption,.caption{font-size:.88em;color:#444} .meta{color:#666;font-size:.85em} nav a{margin-right:1em}
details{margin:.6em 0} details>summary{cursor:pointer;font-weight:600;font-size:.92em;color:#333}
.lead{background:#f7f7f4;border-left:4px solid #8a8;padding:.4em 1em;margin:1em 0} .lead li{margin:.2em 0}
"""


class ReportBuilder:
    """Collect a summary table, sections, figures and tables, then write the report folder.

    Parameters
    ----------
    folder : path
        Output folder; created if needed. Figures are written into it as they are added.
    title : str
        The report's heading.
    image_format : {"png", "svg"}
        File format of the figures.
    dpi : int
        Resolution of PNG figures.
    on_figure : callable, optional
        Called with each figure's file name once it is written (e.g. to advance a progress bar).
    """

    def __init__(
        self,
        folder: str | Path,
        title: str,
        image_format: str = "png",
        dpi: int = 100,
        on_figure: Callable[[str], None] | None = None,
    ) -> None:
        if image_format not in ("png", "svg"):
            raise ConfigError(f"report image format {image_format!r}; expected 'png' or 'svg'")
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(
                f"cannot create the report folder {self.folder}: {err.strerror or err}"
            ) from err
        self.title = title
        self.image_format = image_format
        self.dpi = dpi
        self.summary_table: Table | None = None
        self.preamble: list[str | tuple[str, tuple[str, ...]]] = []
        self.sections: list[Section] = []
        self._figures: list[Path] = []
        self._names: set[str] = set()
        self._on_figure = on_figure

    def set_summary(self, table: Table) -> None:
        """The table shown first in the report."""
        self.summary_table = table

    def add_paragraph_top(self, text: str) -> None:
        """A paragraph above the summary table (what was run)."""
        self.preamble.append(text)

    def add_list_top(self, title: str, items: Sequence[str]) -> None:
        """A titled bullet list above the summary table (e.g. which estimator is best where)."""
        self.preamble.append((title, tuple(items)))

    def section(self, title: str, intro: str = "") -> Section:
        """Start a new section and return it."""
        sec = Section(title=title, intro=intro)
        self.sections.append(sec)
        return sec

    def add_figure(
        self,
        section: Section,
        figure: MplFigure,
        name: str,
        caption: str,
        title: str = "",
        fold: bool = False,
    ) -> Path:
        """Save ``figure`` as ``<name>.<format>`` into the folder and ``section``; folded if ``fold``."""
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
        base, i = safe, 1
        while safe in self._names:
            i += 1
            safe = f"{base}_{i}"
        self._names.add(safe)
        path = self.folder / f"{safe}.{self.image_format}"
        figure.savefig(path, dpi=self.dpi, format=self.image_format)  # layout="constrained" already fits
        self._figures.append(path)
        section.items.append(FigureItem(filename=path.name, title=title, caption=caption, folded=fold))
        if self._on_figure is not None:
            self._on_figure(path.name)
        return path

    def add_table(self, section: Section, table: Table, fold: bool | None = None) -> None:
        """Append a table to ``section``; folded when ``fold``, or by default when longer than FOLD_ROWS."""
        folded = len(table.rows) > FOLD_ROWS if fold is None else fold
        section.items.append(FoldedTable(table) if folded else table)

    def add_paragraph(self, section: Section, text: str) -> None:
        """Append a paragraph of plain text to ``section``."""
        section.items.append(text)

    def _html(self, meta: Mapping[str, object]) -> str:
        esc = html.escape
        parts = [
            "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
            f"<title>{esc(self.title)}</title><style>{_CSS}</style></head><body>",
            f"<h1>{esc(self.title)}</h1>",
            "<p class='meta'>"
            + esc(" · ".join(f"{k}: {v}" for k, v in meta.items()))
            + " · machine-readable: <a href='summary.json'>summary.json</a></p>",
        ]
        if self.sections:
            links = "".join(f"<a href='#s{i}'>{esc(s.title)}</a>" for i, s in enumerate(self.sections, 1))
            parts.append(f"<nav>{links}</nav>")
        for p in self.preamble:
            if isinstance(p, str):
                parts.append(f"<p>{esc(p)}</p>")
            else:
                items = "".join(f"<li>{esc(x)}</li>" for x in p[1])
                parts.append(f"<div class='lead'><b>{esc(p[0])}</b><ul>{items}</ul></div>")
        if self.summary_table is not None:
            parts.append("<h2 id='summary'>Summary</h2>" + self.summary_table.to_html())
        for i, sec in enumerate(self.sections, 1):
            parts.append(f"<h2 id='s{i}'>{i}. {esc(sec.title)}</h2>")
            if sec.intro:
                parts.append(f"<p>{esc(sec.intro)}</p>")
            for item in sec.items:
                if isinstance(item, (Table, FoldedTable)):
                    parts.append(item.to_html())
                elif isinstance(item, FigureItem):
                    t = f"<b>{esc(item.title)}.</b> " if item.title else ""
                    fig_html = (
                        f"<figure><img src='{esc(item.filename)}' alt='{esc(item.title or item.filename)}'>"
                        f"<figcaption>{t}{esc(item.caption)}</figcaption></figure>"
                    )
                    if item.folded:
                        head = esc(item.title or item.filename)
                        fig_html = f"<details><summary>{head} (figure)</summary>{fig_html}</details>"
                    parts.append(fig_html)
                else:
                    parts.append(f"<p>{esc(item)}</p>")
        parts.append("</body></html>")
        return "\n".join(parts)

    def write(
        self, summary: Mapping[str, Any] | None = None, meta: Mapping[str, object] | None = None
    ) -> ReportPaths:
        """Write ``index.html`` and ``summary.json`` (the summary table, ``summary`` and every table).

        Parameters
        ----------
        summary : mapping, optional
            Extra JSON-serialisable content for ``summary.json`` under ``"results"``.
        meta : mapping, optional
            Shown under the title (e.g. seed, duration); ``version`` and ``generated`` are added.
        """
        info: dict[str, object] = {
            "uwbswarm": __version__,
            "generated": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        }
        info.update(meta or {})
        index = self.folder / "index.html"
        index.write_text(self._html(info), encoding="utf-8")
        doc: dict[str, Any] = {
            "title": self.title,
            "meta": {k: _jsonable(v) for k, v in info.items()},
            "summary": self.summary_table.as_records() if self.summary_table else [],
            "sections": [
                {
                    "title": s.title,
                    "tables": [
                        {"title": t.title, "rows": t.as_records()}
                        for t in (it.table if isinstance(it, FoldedTable) else it for it in s.items)
                        if isinstance(t, Table)
                    ],
                    "figures": [it.filename for it in s.items if isinstance(it, FigureItem)],
                }
                for s in self.sections
            ],
            "results": to_jsonable(summary or {}),
        }
        js = self.folder / "summary.json"
        js.write_text(json.dumps(doc, indent=2, allow_nan=False), encoding="utf-8")
        return ReportPaths(folder=self.folder, index=index, summary_json=js, figures=tuple(self._figures))


def to_jsonable(obj: object) -> object:
    """Make nested containers JSON-safe: NaN/inf -> None, numpy scalars -> Python, tuples -> lists."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Sequence) and not isinstance(obj, str):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):
        return to_jsonable(obj.tolist())
    return _jsonable(obj)
