"""The HTML of every report page: tables, escaping, number format, embedded PNGs, the CSS.

One escaping rule: whatever a caller hands in (a cell, a header, a title, a
list item) is text and is escaped here, unless it is :class:`Html` (made by
:func:`safe`, or returned by a function of this module: a link, an image, a
table). So a name read from a file can never inject markup, and markup built
on purpose is never escaped twice.

Used by the QA report (:mod:`.report`), the camera check's report and section
(:mod:`.camera_report`) and the dataset report (:mod:`sportspose.qa.batch.dataset_report`).
"""
import base64
import html
import math
from collections.abc import Iterable, Sequence

__all__ = ["CSS", "Html", "escape", "img", "items", "link", "number", "page", "safe", "table"]


class Html(str):
    """Text that is already HTML: written as it is, never escaped again."""

    __slots__ = ()


def safe(markup: str) -> Html:
    """Mark ``markup`` as HTML built on purpose (it must hold no unescaped text from a file)."""
    return Html(markup)


def escape(value: object) -> Html:
    """``value`` as HTML: :class:`Html` as it is, anything else as escaped text (``str(value)``)."""
    if isinstance(value, Html):
        return value
    return Html(html.escape(str(value)))


def number(value: float | None, digits: int = 1) -> str:
    """A number for a report cell: ``digits`` decimals, ``n/a`` for None, NaN or an infinity."""
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _cls(cls: str | None) -> str:
    return f' class="{html.escape(cls)}"' if cls else ""


def table(header: Sequence[object], rows: Iterable[Sequence[object]], *,
          row_classes: Sequence[str | None] | None = None,
          cell_classes: Sequence[Sequence[str | None] | None] | None = None) -> Html:
    """An HTML table; every header and cell is escaped unless it is :class:`Html`.

    Parameters
    ----------
    header : sequence, length n_columns
    rows : iterable of sequences, each of length n_columns
    row_classes : sequence of str or None, length n_rows, optional
        CSS class of each ``<tr>`` ("" or None: none).
    cell_classes : sequence, length n_rows, optional
        Per row None or a sequence (length n_columns) of each ``<td>``'s class.
    """
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = []
    for i, r in enumerate(rows):
        cells = cell_classes[i] if cell_classes else None
        tds = "".join(f"<td{_cls(cells[k] if cells else None)}>{escape(c)}</td>" for k, c in enumerate(r))
        body.append(f"<tr{_cls(row_classes[i] if row_classes else None)}>{tds}</tr>")
    return Html(f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")


def img(png: bytes, alt: str) -> Html:
    """A PNG embedded as a data URI (the page refers to no file or URL)."""
    data = base64.b64encode(png).decode("ascii")
    return Html(f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">')


def link(href: str, text: object) -> Html:
    """``<a href>``: ``href`` (a relative path) and ``text`` escaped (``text`` unless :class:`Html`)."""
    return Html(f'<a href="{html.escape(href)}">{escape(text)}</a>')


def items(entries: Iterable[object], *, cls: str = "notes", prefix: str = "") -> Html:
    """A ``<ul>`` of ``entries`` (each escaped unless :class:`Html`), each after ``prefix`` (text)."""
    pre = html.escape(prefix)
    return Html(f'<ul class="{html.escape(cls)}">' + "".join(f"<li>{pre}{escape(e)}</li>" for e in entries)
                + "</ul>")


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1180px;
color:#222;background:#fff}h1{margin-bottom:4px}h2{border-bottom:2px solid #ddd;padding-bottom:4px;margin-top:32px}
table{border-collapse:collapse;margin:8px 0;font-size:14px}th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}tr.total td{font-weight:bold;background:#fafafa}
tr.bad td{background:#fde8e8}img{max-width:100%;display:block;margin:8px 0}
.verdict{font-size:20px;font-weight:bold;padding:10px 14px;border-radius:6px;display:inline-block}
.pass{background:#dff5df;color:#135d13}.fail{background:#fde2e2;color:#8a1010}
.incomplete{background:#fff1cc;color:#7a4b00}ul.not-scored li{color:#7a4b00}.note{color:#555;font-size:13px}
ul.notes li{margin:2px 0}
td.bad{background:#fde2e2;color:#8a1010}td.missing{background:#fff1cc;color:#7a4b00}ul.failures li{color:#8a1010}
.gallery{display:flex;flex-wrap:wrap;gap:10px}.thumb{margin:0;font-size:12px;color:#333;width:min-content}
.thumb img{height:220px;width:auto;max-width:none;margin:0 0 2px 0;border:1px solid #ccc}
"""
"""The one style sheet of every page (the dataset report's cell classes: the next-to-last line; the worst-frame
gallery's: the last)."""


def page(title: object, body: str) -> str:
    """A whole self-contained page: ``title`` (escaped unless :class:`Html`) and ``body`` (HTML)."""
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{escape(title)}</title>"
            f"<style>{CSS}</style></head><body>\n{body}\n</body></html>\n")
