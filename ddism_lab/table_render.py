r"""Table I rendered for people: Markdown (GitHub) and LaTeX (booktabs + siunitx).

Markdown. Numbers with 4 significant digits; free-text cells (network, ``Z_i``, notes, paths,
overrides) in code spans, so ``x1**2`` or ``paper_ring`` never turn bold or italic and ``|``
cannot split a cell.

LaTeX. A ``table*`` (the paper's float, the text width of a two-column page) with booktabs
rules, numeric columns as siunitx ``S`` columns aligned on the decimal marker (their
``table-format`` computed from the values), every text cell escaped (``<`` is ``\textless{}``,
never an inverted exclamation mark), ``Z_i`` typeset as mathematics from the expression tree
(:mod:`ddism_lab.texmath`) and no ``\resizebox``: the default column set fits the page at
``\small``; ``columns="all"`` gives every column (wide: for a landscape page or a CSV viewer).
Needs ``\usepackage{booktabs,siunitx,array}`` (:func:`latex_document` makes a compilable
document).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import pandas as pd

__all__ = [
    "INT_COLUMNS",
    "dictionary_latex",
    "FLOAT_COLUMNS",
    "TEX_COLUMNS",
    "latex_escape",
    "fmt_cell",
    "display_frame",
    "to_markdown",
    "to_latex",
    "latex_document",
    "LATEX_PACKAGES",
]

INT_COLUMNS = ("N", "paper N", "seed")
FLOAT_COLUMNS = (
    "RT (sec)",
    "RT SDP (sec)",
    "MU (Mb)",
    "held (Mb)",
    "kappa",
    "paper kappa",
    "paper RT (sec)",
    "paper MU (Mb)",
    "kappa_i",
    "mu_i",
    "design wall (s)",
)
#: Free-text columns shown as code spans in Markdown.
CODE_COLUMNS = ("Network", "Available Z_i", "note", "overrides", "run", "T counts")
#: The LaTeX default (paper-width) columns, when present in the frame.
TEX_COLUMNS = (
    "Available Z_i",
    "Topology",
    "N",
    "T",
    "RT (sec)",
    "RT SDP (sec)",
    "MU (Mb)",
    "held (Mb)",
    "kappa",
    "certified",
    "paper RT (sec)",
    "paper MU (Mb)",
    "status",
)
LATEX_PACKAGES = ("booktabs", "siunitx", "array")
LATEX_HEADERS = {
    "Available Z_i": r"Available $\mathcal{Z}_i(x_i)$",
    "N": r"$N$",
    "T": r"$\mathcal{T}$ (share)",
    "RT (sec)": r"\textsf{RT} (s)",
    "RT SDP (sec)": r"$\textsf{RT}_{\mathrm{SDP}}$ (s)",
    "MU (Mb)": r"\textsf{MU} (Mb)",
    "held (Mb)": r"held (Mb)",
    "kappa": r"$\kappa$",
    "paper N": r"$N$",
    "paper kappa": r"$\kappa$",
    "paper RT (sec)": r"\textsf{RT} (s)",
    "paper MU (Mb)": r"\textsf{MU} (Mb)",
    "kappa_i": r"$\kappa_i$",
    "mu_i": r"$\mu_i$",
}
#: Header groups of the LaTeX table (a spanning header over consecutive member columns).
LATEX_GROUPS = {
    "RT (sec)": "cost per subsystem",
    "RT SDP (sec)": "cost per subsystem",
    "MU (Mb)": "cost per subsystem",
    "held (Mb)": "cost per subsystem",
    "paper N": "paper",
    "paper kappa": "paper",
    "paper RT (sec)": "paper",
    "paper MU (Mb)": "paper",
}
MISSING = "-"
_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    '"': "''",
}
_UNICODE = {
    "κ": r"$\kappa$",
    "μ": r"$\mu$",
    "ρ": r"$\rho$",
    "σ": r"$\sigma$",
    "Θ": r"$\Theta$",
    "θ": r"$\theta$",
    "Ξ": r"$\Xi$",
    "α": r"$\alpha$",
    "γ": r"$\gamma$",
    "≤": r"$\leq$",
    "≥": r"$\geq$",
    "≠": r"$\neq$",
    "±": r"$\pm$",
    "×": r"$\times$",
    "·": r"$\cdot$",
    "–": "--",
    "—": "---",
    "…": r"\dots{}",
}


def latex_escape(text: Any) -> str:
    r"""Escape every character LaTeX treats specially (text mode, pdflatex-safe).

    Examples
    --------
    >>> print(latex_escape("paper_ring 5% {a} < 0.2 | b"))
    paper\_ring 5\% \{a\} \textless{} 0.2 \textbar{} b
    >>> print(latex_escape("κ ≤ 1"))
    $\kappa$ $\leq$ 1
    """
    out = []
    for ch in str(text):
        if ch in _LATEX_SPECIALS:
            out.append(_LATEX_SPECIALS[ch])
        elif ch in _UNICODE:
            out.append(_UNICODE[ch])
        elif ord(ch) > 127:
            out.append(f"[U+{ord(ch):04X}]")  # not in pdflatex's default fonts
        else:
            out.append(ch)
    return "".join(out)


def _is_missing(value: Any) -> bool:
    if value is None or value is pd.NA:
        return True
    return isinstance(value, float) and math.isnan(value)


def fmt_cell(col: str, value: Any) -> str:
    """A cell as text: 4 significant digits, ``yes``/``no``, ``-`` when missing."""
    if _is_missing(value):
        return MISSING
    if col == "certified":
        return "yes" if bool(value) else "no"
    if col in INT_COLUMNS:
        return str(int(value))
    if col in FLOAT_COLUMNS:
        text = f"{float(value):.4g}"
        # the paper reports RT as an upper bound ("< 0.2")
        return f"< {text}" if col == "paper RT (sec)" else text
    return str(value)


def display_frame(df: pd.DataFrame) -> pd.DataFrame:
    """Every cell formatted by :func:`fmt_cell`."""
    return pd.DataFrame({c: [fmt_cell(c, v) for v in df[c]] for c in df.columns}, dtype=object)


# ---------------------------------------------------------------------------------- Markdown


def _code_span(text: str) -> str:
    if text == MISSING or not text:
        return text
    text = text.replace("|", "\\|")
    fence = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def to_markdown(df: pd.DataFrame, caption: str) -> str:
    """GitHub pipe table, free text in code spans, preceded by the caption.

    Examples
    --------
    >>> df = pd.DataFrame({"Network": ["paper_ring"], "Available Z_i": ["[x1**2; x1*x2]"]})
    >>> print(to_markdown(df, "Cap."))  # doctest: +NORMALIZE_WHITESPACE
    **Table I.** Cap.
    <BLANKLINE>
    | Network      | Available Z_i    |
    |:-------------|:-----------------|
    | `paper_ring` | `[x1**2; x1*x2]` |
    <BLANKLINE>
    """
    disp = display_frame(df)
    for col in disp.columns:
        if col in CODE_COLUMNS:
            disp[col] = [_code_span(v) for v in disp[col]]
        else:
            disp[col] = [v.replace("|", "\\|") for v in disp[col]]
    body = disp.to_markdown(index=False, disable_numparse=True)
    return f"**Table I.** {caption}\n\n{body}\n"


# ---------------------------------------------------------------------------------- LaTeX


def _terms(cell: Any) -> list[str] | None:
    """The dictionary terms of an ``Available Z_i`` cell (``"[x1; x1**2]"``)."""
    if _is_missing(cell):
        return None
    text = str(cell).strip()
    if not (text.startswith("[") and text.endswith("]")):
        return None
    return [t.strip() for t in text[1:-1].split(";") if t.strip()]


def dictionary_latex(cell: Any) -> str:
    r"""``[$x_{1}$; $x_{1}^{2}$; ...]``: each term as math (text where it does not parse).

    Examples
    --------
    >>> print(dictionary_latex("[x1; x1*x2; sin(x1)]"))
    {[}$x_{1}$; $x_{1} x_{2}$; $\sin\left(x_{1}\right)${]}
    """
    from ddism_lab.texmath import term_to_latex

    terms = _terms(cell)
    if terms is None:
        return latex_escape(fmt_cell("Available Z_i", cell))
    parts = []
    for t in terms:
        tex = term_to_latex(t)
        parts.append(f"${tex}$" if tex is not None else latex_escape(t))
    # "{[}": a bare "[" after a row's "\\" would be read as its optional argument
    return "{[}" + "; ".join(parts) + "{]}"


_NUM = re.compile(r"^(?P<sign>-?)(?P<int>\d+)(?:\.(?P<dec>\d+))?(?:e(?P<exp>[-+]?\d+))?$")


def _s_column(strings: list[str]) -> tuple[list[str], str]:
    """Cells and ``table-format`` of an siunitx S column (text cells braced)."""
    nums = [s for s in strings if _NUM.match(s)]
    if any("e" in s for s in nums):  # one notation per column
        strings = [f"{float(s):.3e}" if _NUM.match(s) else s for s in strings]
        nums = [s for s in strings if _NUM.match(s)]
    bounds = [s[2:] for s in strings if s.startswith("< ") and _NUM.match(s[2:])]
    ms = [_NUM.match(s) for s in nums + bounds]
    if not ms:
        return [f"{{{latex_escape(s)}}}" for s in strings], "1.0"
    sign = "-" if any(m["sign"] for m in ms) else ""
    ints = max(len(m["int"]) for m in ms)
    decs = max(len(m["dec"] or "") for m in ms)
    fmt = f"{sign}{ints}.{decs}"
    exps = [m["exp"] for m in ms if m["exp"]]
    if exps:
        esign = "-" if any(e.startswith("-") for e in exps) else ""
        fmt += f"e{esign}{max(len(e.lstrip('+-')) for e in exps)}"
    cells = []
    for s in strings:
        if _NUM.match(s):
            cells.append(s)
        elif s.startswith("< ") and _NUM.match(s[2:]):
            cells.append(rf"{{${{<}}\,{s[2:]}$}}")
        else:
            cells.append(f"{{{latex_escape(s)}}}")
    return cells, fmt


def _stacked(lines: list[str], pos: str = "t", align: str = "l") -> str:
    if len(lines) == 1:
        return lines[0]
    return rf"\begin{{tabular}}[{pos}]{{@{{}}{align}@{{}}}}" + r"\\ ".join(lines) + r"\end{tabular}"


def _two_line(head: str) -> str:
    """``RT (s)`` -> ``RT`` over ``(s)`` (narrow numeric columns)."""
    name, sep, unit = head.rpartition(" (")
    if not sep:
        return head
    return _stacked([name, f"({unit}"], pos="b", align="c")


def _header_rows(cols: list[str], heads: list[str]) -> list[str]:
    """The header line(s): a group row with \\cmidrule under it when columns are grouped."""
    groups = [LATEX_GROUPS.get(c) for c in cols]
    if not any(groups):
        return [" & ".join(heads) + r" \\"]
    top, rules, k = [], [], 0
    while k < len(cols):
        g = groups[k]
        j = k
        while j + 1 < len(cols) and g is not None and groups[j + 1] == g:
            j += 1
        if g is None:
            top.append("")
        else:
            top.append(rf"\multicolumn{{{j - k + 1}}}{{c}}{{{latex_escape(g)}}}")
            rules.append(rf"\cmidrule(lr){{{k + 1}-{j + 1}}}")
        k = j + 1
    return [" & ".join(top) + r" \\", " ".join(rules), " & ".join(heads) + r" \\"]


def to_latex(
    df: pd.DataFrame,
    caption: str,
    label: str,
    *,
    columns: str | Sequence[str] = "paper",
    caption_tex: str | None = None,
) -> str:
    r"""LaTeX ``table*`` (booktabs, siunitx S columns, no scaling), every cell escaped.

    Parameters
    ----------
    df : pandas.DataFrame
        The table (raw values, :data:`ddism_lab.tables.COLUMNS` or a subset).
    caption : str
        Plain-text caption (escaped).
    label : str
        ``\label``.
    columns : "paper", "all" or sequence of str
        ``paper``: :data:`TEX_COLUMNS` present in ``df`` (fits a two-column page's text
        width); ``all``: every column of ``df``; or an explicit list.
    caption_tex : str, optional
        Extra caption text already in LaTeX (appended unescaped).

    Returns
    -------
    str
        The ``table*`` environment; needs ``\usepackage{booktabs,siunitx,array}``.
    """
    if isinstance(columns, str):
        if columns not in ("paper", "all"):
            raise ValueError(f"columns must be 'paper', 'all' or a list; got {columns!r}")
        cols = list(df.columns) if columns == "all" else [c for c in TEX_COLUMNS if c in df]
    else:
        cols = [c for c in columns if c in df]
    if columns == "paper" and "status" in cols and (df["status"].fillna("") == "complete").all():
        cols.remove("status")  # shown only when a run is not complete
    cap = latex_escape(caption)
    lists = [str(v) for v in df["Available Z_i"] if _terms(v)] if "Available Z_i" in df else []
    if columns == "paper" and lists and len(set(lists)) == 1:
        # one dictionary for every run that reports one: said once, in the caption (the
        # paper's multirow); a run without it (failed early) loses nothing the CSV lacks
        cols.remove("Available Z_i")
        cap += r" For every network, $\mathcal{Z}_i(x_i) = {}$" + dictionary_latex(lists[0]) + "."
    if caption_tex:
        cap += " " + caption_tex
    disp = display_frame(df[cols])
    spec, heads, body_cols = [], [], []
    for c in cols:
        head = LATEX_HEADERS.get(c, latex_escape(c))
        strings = list(disp[c])
        if c in INT_COLUMNS or c in FLOAT_COLUMNS:
            cells, fmt = _s_column(strings)
            spec.append(f"S[table-format={fmt}]")
            heads.append(f"{{{_two_line(head)}}}")
        elif c == "Available Z_i":
            cells = [dictionary_latex(v) for v in df[c]]
            spec.append(r">{\raggedright\arraybackslash}p{3.3cm}")
            heads.append(head)
        elif c == "T":
            cells = [_stacked([latex_escape(p.strip()) for p in s.split("/")]) for s in strings]
            cells = [s.replace(r" \%", r"\,\%") for s in cells]
            spec.append("l")
            heads.append(head)
        elif c in ("note", "overrides", "run"):
            cells = [latex_escape(s) for s in strings]
            spec.append(r">{\raggedright\arraybackslash}p{4cm}")
            heads.append(head)
        else:
            cells = [latex_escape(s) for s in strings]
            spec.append("l")
            heads.append(head)
        body_cols.append(cells)
    lines = [
        "% Table I (ddism-table); needs \\usepackage{" + ",".join(LATEX_PACKAGES) + "}",
        r"\begin{table*}[t]",
        r"\centering",
        rf"\caption{{{cap}}}",
        rf"\label{{{label}}}",
        r"\footnotesize" if "Available Z_i" in cols else r"\small",
        r"\setlength{\tabcolsep}{3pt}",
        r"\sisetup{group-digits=none}",
        r"\begin{tabular}{@{}" + " ".join(spec) + "@{}}",
        r"\toprule",
        *_header_rows(cols, heads),
        r"\midrule",
    ]
    for row in zip(*body_cols, strict=True):
        lines.append(" & ".join(row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}", ""]
    return "\n".join(lines)


def latex_document(table_tex: str, *, twocolumn: bool = True) -> str:
    """A compilable document around :func:`to_latex`'s output (an IEEE-like page)."""
    opts = "10pt,twocolumn" if twocolumn else "10pt"
    return "\n".join(
        [
            rf"\documentclass[{opts}]{{article}}",
            r"\usepackage[letterpaper,margin=0.67in]{geometry}",  # IEEE text width 7.16 in
            r"\usepackage{" + ",".join(LATEX_PACKAGES) + "}",
            r"\begin{document}",
            table_tex,
            r"\end{document}",
            "",
        ]
    )
