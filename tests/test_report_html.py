"""The one HTML module of every report page: one escaping rule, one number format, one style sheet."""
import ast
import html
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np

from sportspose.qa.batch.dataset_report import write_dataset_outputs
from sportspose.qa.validation import report_html, tables
from sportspose.qa.validation.report_html import CSS, Html, escape, items, link, number, page, safe, table

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = '<script>alert("x")</script> & \'q\''


class _Cells(HTMLParser):
    """The text of every <th>/<td>, as a browser reads it (entities decoded), and every tag seen."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.cells, self.tags, self._in = [], [], None

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag in ("td", "th"):
            self._in = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._in is not None:
            self.cells.append("".join(self._in))
            self._in = None

    def handle_data(self, data):
        if self._in is not None:
            self._in.append(data)


def _parse(text):
    p = _Cells()
    p.feed(text)
    return p


def test_cells_are_text_unless_marked_html():
    t = table(["a<b", "n"], [[HOSTILE, number(1.25)], [safe("<b>bold</b>"), link("x/report.html", "S&1")]],
              row_classes=["total", None], cell_classes=[None, ["bad", None]])
    p = _parse(t)
    assert p.cells == ["a<b", "n", HOSTILE, "1.2", "bold", "S&1"]   # the hostile text reads back as itself
    assert "script" not in p.tags and p.tags.count("b") == 1 and p.tags.count("a") == 1
    assert '<tr class="total">' in t and '<td class="bad"><b>bold</b></td>' in t
    assert '<a href="x/report.html">S&amp;1</a>' in t
    # Escaping is done once: Html stays as it is, text is escaped exactly as the standard library does.
    assert escape(escape(HOSTILE)) == html.escape(HOSTILE) and isinstance(escape("x"), Html)
    assert items(["a<b", safe("<i>c</i>")], cls="notes x", prefix="warning: ") == (
        '<ul class="notes x"><li>warning: a&lt;b</li><li>warning: <i>c</i></li></ul>')


def test_number_format():
    assert [number(v) for v in (1.25, 1.35, -0.04, 12345.678)] == ["1.2", "1.4", "-0.0", "12345.7"]
    assert number(2.0, 2) == "2.00" and number(np.float64(3.14159), 3) == "3.142"
    assert {number(v) for v in (None, float("nan"), float("inf"), -np.inf)} == {"n/a"}


def test_page_is_self_contained_with_the_one_style_sheet():
    text = page(HOSTILE, "<p>x</p>")
    assert text.startswith("<!DOCTYPE html>\n") and text.endswith("</body></html>\n")
    assert f"<title>{html.escape(HOSTILE)}</title>" in text and f"<style>{CSS}</style>" in text
    assert text.count("<script") == 0


def test_dataset_report_escapes_names_from_files_once(tmp_path):
    name = 'S<1>&"x"'
    trials = [tables.TrialErrors("t", "jump", {a: np.full((5, 17), 10.0) for a in ("none", "hip", "procrustes")})]
    qa_dir = tmp_path / "s1" / "qa"
    qa_dir.mkdir(parents=True)
    tables.write_csv(tables.per_activity_table(trials), qa_dir / "per_activity.csv")
    tables.write_csv(tables.per_joint_table(trials), qa_dir / "per_joint.csv")
    files = {"title": HOSTILE, "stats": "st&ats",
             "sessions": [{"name": name, "subject": name, "qa": "done", "qa_dir": "s1/qa", "camera_check": "none",
                           "summary": {"verdict": "PASS", "not_scored": [HOSTILE]},
                           "failures": [["detect", "trial<2>", "bad & worse"]]}]}
    write_dataset_outputs(tmp_path, files)
    text = (tmp_path / "dataset_report.html").read_text(encoding="utf-8")
    assert "<script>" not in text and f"<style>{CSS}</style>" in text
    p = _parse(text)
    assert name in p.cells                                   # decoded once: the name itself, not &amp;lt;
    assert "&amp;amp;" not in text and "&amp;lt;" not in text
    assert f'<a href="s1/qa/report.html">{html.escape(name)}</a>' in text
    assert f"<li>{html.escape(name)} / trial&lt;2&gt;: detect failed: bad &amp; worse</li>" in text
    assert f"<li>{html.escape(name)}: not scored: {html.escape(HOSTILE)}</li>" in text
    assert '<a href="st&amp;ats/kinematics.csv">kinematics.csv</a>' in text
    assert re.search(r'<td class="pass">PASS</td>', text)


def test_only_the_html_module_escapes_or_styles():
    # One way to do it: no other module escapes HTML itself or carries a style sheet.
    offenders = []
    for path in sorted((ROOT / "qa").rglob("*.py")):
        if path == Path(report_html.__file__).resolve():
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import) and any(a.name == "html" for a in node.names):
                offenders.append(f"{path.relative_to(ROOT)}: import html")
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and "<style" in node.value:
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: a style sheet")
    assert offenders == []
