"""Read the tables of a LaTeX source: table environments, their label, column spec and cell text.

Used to check the published numbers (``published_tables.yaml``) against the paper's source and to
check our own generated LaTeX structurally (balanced braces, one cell per column on every row).

The parser is deliberately small and explicit. It handles what the paper's tables use:

- comments (``%`` to the end of the line, ``\\%`` kept), so a commented-out ``\\begin{table*}`` is
  not a table;
- ``tabular`` (``[pos]{spec}``) and ``tabularx`` (``{width}{spec}``); rows end at ``\\\\``, cells
  split at unescaped ``&``; rules (``\\hline``, ``\\cline{..}``, ``\\specialrule{..}{..}{..}``) and
  ``\\rowcolor{..}`` are dropped wherever they are;
- cell markup: ``\\textbf{}``, ``\\underline{}``, ``\\emph{}`` ... are unwrapped, ``\\cellcolor{}``,
  ``\\cite{}``, ``\\footnote{}``, ``\\tnote{}``, ``\\footnotemark`` and superscript footnote marks
  (``$^{*}$``, ``$^\\dagger$``) are dropped, ``\\multirow{n}{w}{X}`` / ``\\multicolumn{n}{s}{X}`` keep
  ``X`` (and ``\\multicolumn`` counts for ``n`` columns), ``$\\times$`` becomes ``×`` and
  ``$\\bullet$`` becomes ``•``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "LatexTableError",
    "TexTable",
    "TexRow",
    "strip_comments",
    "find_tables",
    "table_by_label",
    "column_count",
    "clean_cell",
    "parse_tabular_rows",
    "brace_balance_errors",
]


class LatexTableError(ValueError):
    """The LaTeX source has no such table, or a table that cannot be parsed."""


@dataclass(frozen=True)
class TexRow:
    """One row of a tabular: ``cells`` is the cleaned text, ``spans`` the columns each cell covers."""

    cells: tuple[str, ...]
    spans: tuple[int, ...]
    raw: str

    @property
    def width(self) -> int:
        return sum(self.spans)


@dataclass(frozen=True)
class TexTable:
    """A table environment: its position among the tables (1-based), label, caption and rows."""

    ordinal: int
    label: str | None
    caption: str
    n_columns: int
    rows: tuple[TexRow, ...]


_COMMENT = re.compile(r"(?<!\\)%.*")
_ENV = re.compile(r"\\begin\{(table\*?)\}(.*?)\\end\{\1\}", re.S)
# Macros dropped together with their brace arguments (count), and unwrapped ones (keep the last arg).
_DROP_ARGS = {
    "cellcolor": 1,
    "rowcolor": 1,
    "cite": 1,
    "citep": 1,
    "citet": 1,
    "footnote": 1,
    "tnote": 1,
    "label": 1,
    "cline": 1,
    "specialrule": 3,
    "arrayrulecolor": 1,
    "vspace": 1,
    "hspace": 1,
    "cmidrule": 1,
    "hline": 0,
    "toprule": 0,
    "midrule": 0,
    "bottomrule": 0,
    "footnotemark": 0,
    "betterdown": 0,
    "betterup": 0,
    "dagger": 0,
    "ddagger": 0,
    "ast": 0,
    "noalign": 1,
    "scriptsize": 0,
    "footnotesize": 0,
    "small": 0,
    "centering": 0,
    "tabularnewline": 0,
}
_UNWRAP = {
    "textbf": 1,
    "underline": 1,
    "emph": 1,
    "textit": 1,
    "mathbf": 1,
    "text": 1,
    "textrm": 1,
    "boldsymbol": 1,
    "textsc": 1,
    "mbox": 1,
    "makecell": 1,
    "multirow": 3,
    "multicolumn": 3,
}
_SYMBOLS = {
    "times": "×",
    "bullet": "•",
    "checkmark": "✓",
    "pm": "±",
    "cdot": "·",
    "%": "%",
    "&": "&",
    "_": "_",
    "#": "#",
    ",": " ",
    ";": " ",
    "!": "",
    " ": " ",
    "quad": " ",
    "downarrow": "↓",
    "uparrow": "↑",
    "delta": "δ",
    "sim": "~",
}


def strip_comments(tex: str) -> str:
    """Remove ``%`` comments (an escaped ``\\%`` stays)."""
    return "\n".join(_COMMENT.sub("", line) for line in tex.splitlines())


def _group(text: str, i: int, open_: str = "{", close: str = "}") -> tuple[str, int]:
    """The balanced group starting at ``text[i] == open_``: (content, index after the group)."""
    if i >= len(text) or text[i] != open_:
        raise LatexTableError(f"expected {open_!r} at offset {i}: {text[i : i + 30]!r}")
    depth = 0
    for j in range(i, len(text)):
        c = text[j]
        if c == "\\":
            continue
        if c == open_ and (j == 0 or text[j - 1] != "\\"):
            depth += 1
        elif c == close and text[j - 1] != "\\":
            depth -= 1
            if depth == 0:
                return text[i + 1 : j], j + 1
    raise LatexTableError(f"unbalanced {open_}{close} group starting {text[i : i + 40]!r}")


def _skip_ws(text: str, i: int) -> int:
    while i < len(text) and text[i] in " \t\n":
        i += 1
    return i


def _read_args(text: str, i: int, n: int) -> tuple[list[str], int]:
    """Up to ``n`` brace arguments after offset ``i`` (optional ``[..]`` arguments are skipped)."""
    args: list[str] = []
    while True:
        j = _skip_ws(text, i)
        if j < len(text) and text[j] == "[":
            _, i = _group(text, j, "[", "]")
            continue
        if len(args) == n or j >= len(text) or text[j] != "{":
            return args, i
        arg, i = _group(text, j)
        args.append(arg)


def _expand(text: str) -> tuple[str, int]:
    """Cell text without markup, and the columns a leading ``\\multicolumn`` spans (else 1)."""
    out: list[str] = []
    span = 1
    i = 0
    while i < len(text):
        c = text[i]
        if c != "\\":
            out.append(c)
            i += 1
            continue
        m = re.match(r"\\([A-Za-z]+\*?|.)", text[i:])
        name = m.group(1) if m else ""
        i += len(m.group(0)) if m else 1
        base = name.rstrip("*")
        if base in _UNWRAP:
            args, i = _read_args(text, i, _UNWRAP[base])
            if base == "multicolumn" and args and args[0].strip().isdigit():
                span = int(args[0])
            inner, _ = _expand(args[-1]) if args else ("", 1)
            out.append(inner)
        elif base in _DROP_ARGS:
            _, i = _read_args(text, i, _DROP_ARGS[base])
        elif name in _SYMBOLS:
            out.append(_SYMBOLS[name])
        elif base == "kern":
            k = re.match(r"\s*-?[\d.]+\s*[a-z]{2}", text[i:])
            i += len(k.group(0)) if k else 0
        else:
            # An unknown macro keeps its arguments' text (e.g. \small{..}); its name is dropped.
            pass
    return "".join(out), span


def clean_cell(cell: str) -> tuple[str, int]:
    """Visible text of one cell (whitespace collapsed) and its column span.

    Superscripts are footnote marks in a table body (``0.089$^{*}$``): they are dropped.
    """
    text, span = _expand(cell)
    text = re.sub(r"\^\{[^{}]*\}|\^.", "", text)
    text = text.replace("$", "").replace("{", "").replace("}", "").replace("~", " ")
    return " ".join(text.split()), span


def column_count(spec: str) -> int:
    """Columns declared by a tabular column spec (``|l|c|CCC!{\\vrule}CCC|``, ``*{3}{c}``, ``p{2cm}``)."""
    n = 0
    i = 0
    while i < len(spec):
        c = spec[i]
        if c in "!@><":
            _, i = _group(spec, _skip_ws(spec, i + 1))
        elif c in "pmb" and spec[i + 1 : i + 2] == "{":
            _, i = _group(spec, i + 1)
            n += 1
        elif c == "*":
            count, i = _group(spec, _skip_ws(spec, i + 1))
            inner, i = _group(spec, _skip_ws(spec, i))
            n += int(count) * column_count(inner)
        elif c.isalpha():
            n += 1
            i += 1
        else:  # | : space
            i += 1
    return n


_ROW_DROP = re.compile(r"\\(hline|toprule|midrule|bottomrule)\b")


def parse_tabular_rows(body: str) -> tuple[TexRow, ...]:
    """Split a tabular body into rows (at ``\\\\``) and cells (at unescaped ``&``); empty rows dropped."""
    rows: list[TexRow] = []
    for raw in re.split(r"\\\\(?:\[[^\]]*\])?|\\tabularnewline", body):
        text = _ROW_DROP.sub(" ", raw)
        # Row-level commands may sit before the first cell: remove them with their arguments.
        for name, n in (("cline", 1), ("specialrule", 3), ("rowcolor", 1), ("cmidrule", 1), ("noalign", 1)):
            while (k := text.find("\\" + name)) >= 0:
                _, end = _read_args(text, k + len(name) + 1, n)
                text = text[:k] + " " + text[end:]
        if not text.strip():
            continue
        parts = re.split(r"(?<!\\)&", text)
        cleaned = [clean_cell(p) for p in parts]
        rows.append(TexRow(tuple(c for c, _ in cleaned), tuple(s for _, s in cleaned), raw.strip()))
    return tuple(rows)


def find_tables(tex: str) -> list[TexTable]:
    """Every ``table`` / ``table*`` environment of the source, in order, with its first tabular parsed.

    Raises:
        LatexTableError: a table environment holds no tabular, or a malformed one.
    """
    src = strip_comments(tex)
    tables: list[TexTable] = []
    for ordinal, m in enumerate(_ENV.finditer(src), start=1):
        env = m.group(2)
        label_m = re.search(r"\\label\{([^}]*)\}", env)
        cap_i = env.find("\\caption")
        caption = ""
        if cap_i >= 0:
            args, _ = _read_args(env, cap_i + len("\\caption"), 1)
            caption = clean_cell(args[0])[0] if args else ""
        tab = re.search(r"\\begin\{(tabularx?)\}", env)
        if tab is None:
            raise LatexTableError(f"table {ordinal} ({label_m.group(1) if label_m else 'no label'}): no tabular inside")
        kind = tab.group(1)
        args, start = _read_args(env, tab.end(), 2 if kind == "tabularx" else 1)
        if len(args) != (2 if kind == "tabularx" else 1):
            raise LatexTableError(f"table {ordinal}: cannot read the {kind} column spec")
        end = env.find(f"\\end{{{kind}}}", start)
        if end < 0:
            raise LatexTableError(f"table {ordinal}: \\begin{{{kind}}} without \\end{{{kind}}}")
        tables.append(
            TexTable(
                ordinal,
                label_m.group(1) if label_m else None,
                caption,
                column_count(args[-1]),
                parse_tabular_rows(env[start:end]),
            )
        )
    return tables


def table_by_label(tex: str, label: str) -> TexTable:
    """The table environment whose ``\\label`` is ``label``.

    Raises:
        LatexTableError: no table carries that label (the message lists the labels found).
    """
    tables = find_tables(tex)
    for t in tables:
        if t.label == label:
            return t
    raise LatexTableError(f"no table labelled {label!r} (labels found: {[t.label for t in tables]})")


def brace_balance_errors(tex: str) -> list[str]:
    """Unbalanced ``{}`` and ``\\begin``/``\\end`` pairs of a LaTeX text (empty list when balanced)."""
    errors: list[str] = []
    depth = 0
    src = strip_comments(tex)
    for lineno, line in enumerate(src.splitlines(), start=1):
        for j, c in enumerate(line):
            if j > 0 and line[j - 1] == "\\":
                continue
            if c == "{":
                depth += 1
            elif c == "}":
                depth -= 1
                if depth < 0:
                    errors.append(f"line {lineno}: '}}' without an opening '{{'")
                    depth = 0
    if depth:
        errors.append(f"{depth} '{{' never closed")
    stack: list[str] = []
    for m in re.finditer(r"\\(begin|end)\{([^}]*)\}", src):
        if m.group(1) == "begin":
            stack.append(m.group(2))
        elif not stack or stack.pop() != m.group(2):
            errors.append(f"\\end{{{m.group(2)}}} does not close the open environment")
    errors.extend(f"\\begin{{{env}}} never closed" for env in stack)
    return errors
