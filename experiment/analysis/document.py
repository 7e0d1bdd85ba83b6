"""The report's output formats: tables as CSV (``write_csv``) and ``Doc``, one small document
model rendered to both HTML (with its CSS) and Markdown. (Values go to JSON through
``jaxcross.io.write_json``, the tree's one convention.)"""

from __future__ import annotations

import base64
import csv
import html
import math
from pathlib import Path

import numpy as np

from experiment.analysis.paper import fmt_num
from experiment.analysis.table import Table


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float | np.floating):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_csv(table: Table, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(table.columns)
        for row in table.rows:
            w.writerow([_csv_value(v) for v in row])
    return path


class Doc:
    """A tiny document model rendered to both HTML and Markdown."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def ul(self, items: list[str]):
        if items:
            self.blocks.append(("ul", items))

    def fig(self, path: Path | None, caption: str):
        if path is not None:
            self.blocks.append(("fig", path, caption))

    def table(self, table: Table | None, csv_path: Path | None = None, collapsed: bool = False):
        if table is not None:
            self.blocks.append(("table", table, csv_path, collapsed))

    # --- HTML
    def html(self, title: str) -> str:
        out = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
               f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif kind == "p":
                out.append(f"<p>{html.escape(b[1])}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "fig":
                data = base64.b64encode(b[1].read_bytes()).decode("ascii")
                out.append(f"<figure><img alt='{html.escape(b[2])}' "
                           f"src='data:image/png;base64,{data}'><figcaption>"
                           f"{html.escape(b[2])} <a href='{b[1].relative_to(self.out_dir)}'>"
                           f"PNG</a></figcaption></figure>")
            elif kind == "table":
                out.append(self._html_table(*b[1:]))
        out.append("</body></html>")
        return "\n".join(out)

    def _html_table(self, table: Table, csv_path: Path | None, collapsed: bool) -> str:
        cols = table.show or table.columns
        idx = [table.columns.index(c) for c in cols]
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join(
            "<tr>" + "".join(_html_cell(row[i]) for i in idx) + "</tr>" for row in table.rows)
        link = (f" <a href='{csv_path.relative_to(self.out_dir)}'>CSV</a>"
                if csv_path is not None else "")
        note = f"<p class='note'>{html.escape(table.note)}</p>" if table.note else ""
        inner = (f"<div class='scroll'><table><thead><tr>{head}</tr></thead><tbody>{body}"
                 f"</tbody></table></div>{note}")
        caption = f"{html.escape(table.title)}{link}"
        if collapsed:
            return f"<details><summary>{caption} ({len(table.rows)} rows)</summary>{inner}" \
                   f"</details>"
        return f"<p class='caption'>{caption}</p>{inner}"

    # --- Markdown
    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append("#" * b[1] + " " + b[2])
            elif kind == "p":
                out.append(b[1])
            elif kind == "ul":
                out.append("\n".join(f"- {i}" for i in b[1]))
            elif kind == "fig":
                out.append(f"![{b[2]}]({b[1].relative_to(self.out_dir).as_posix()})\n\n*{b[2]}*")
            elif kind == "table":
                out.append(self._md_table(*b[1:]))
        return "\n\n".join(out) + "\n"

    def _md_table(self, table: Table, csv_path: Path | None, collapsed: bool) -> str:
        link = f" ([CSV]({csv_path.relative_to(self.out_dir).as_posix()}))" if csv_path else ""
        if collapsed:
            return f"**{table.title}**{link}: {len(table.rows)} rows."
        cols = table.show or table.columns
        idx = [table.columns.index(c) for c in cols]
        cell = lambda v: fmt_num(v).replace("|", "\\|").replace("\n", " ")
        lines = [f"**{table.title}**{link}", "",
                 "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(row[i]) for i in idx) + " |" for row in table.rows]
        if table.note:
            lines += ["", f"*{table.note}*"]
        return "\n".join(lines)


def _html_cell(value) -> str:
    """A number stays on one line, right-aligned; text (class ``t``) wraps, so a long cell
    grows down, never pushing the other columns off a 1,200 px page."""
    text = html.escape(fmt_num(value))
    return f"<td class='t'>{text}</td>" if isinstance(value, str) else f"<td>{text}</td>"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1200px;padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #333}h2{border-bottom:1px solid #bbb;margin-top:2em}
table{border-collapse:collapse;font-size:12px;margin:.3em 0}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:right;vertical-align:top}
td{white-space:nowrap}td.t{white-space:normal;overflow-wrap:anywhere;min-width:6em}
th{background:#f0f0f0}td:first-child,td:nth-child(2),td.t{text-align:left}
.scroll{overflow-x:auto}.note{font-size:12px;color:#555;margin-top:0}
.caption{font-weight:600;margin-bottom:.2em}figure{margin:1em 0}
figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:13px;color:#444}
summary{cursor:pointer;font-weight:600}
"""
