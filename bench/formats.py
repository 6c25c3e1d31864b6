"""Writers the bench commands share: atomic files, and tables as Markdown, CSV and LaTeX."""

from __future__ import annotations

import csv
import io
import os
import pathlib

UNMEASURED = "†"  # marks a table's mean that holds episodes which measured nothing (coverage 0, completeness inf)

_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
        "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}",
        "†": r"\textsuperscript{\dag}"}


def write_atomic(path: pathlib.Path, text: str) -> pathlib.Path:
    """``text`` into ``path`` through a temporary file beside it: a reader never sees half of it."""
    path = pathlib.Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def tex(s: str) -> str:
    """``s`` with LaTeX's special characters escaped."""
    return "".join(_TEX.get(c, c) for c in s)


def markdown_grid(title: str, head: list[str], body: list[list[str]]) -> str:
    lines = [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def csv_grid(head: list[str], body: list[list[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(head)
    w.writerows(body)
    return buf.getvalue()


def latex_grid(title: str, head: list[str], body: list[list[str]], spec: str) -> str:
    """A booktabs table of ``body`` under ``head``, columns as in ``spec`` (e.g. ``llr|ccc``)."""
    lines = [r"\begin{table}[t]", r"  \centering", f"  \\caption{{{tex(title)}}}", r"  \resizebox{\linewidth}{!}{",
             f"  \\begin{{tabular}}{{{spec}}}", r"    \toprule", "    " + " & ".join(tex(h) for h in head) + r" \\",
             r"    \midrule"]
    lines += ["    " + " & ".join(tex(v) for v in r) + r" \\" for r in body]
    lines += [r"    \bottomrule", r"  \end{tabular}", "  }", r"\end{table}"]
    return "\n".join(lines) + "\n"
