"""``tables.pdf``: ``tables.tex`` compiled by pdflatex inside a small two-column article.

The wrapper (:data:`WRAPPER`) is the setting the tables must fit: ``\\documentclass[twocolumn]{article}``
with booktabs, array and graphicx, ``tables.tex`` ``\\input`` in its body. It is compiled in a
temporary folder with ``-interaction=nonstopmode -halt-on-error``; the PDF carries no date and no
trailer id, so the same tables give the same bytes. On success the folder is removed; on a failure
it is kept, and the error names its log and the log's first error line.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["WRAPPER", "LatexBuildError", "LatexPdf", "find_pdflatex", "compile_tables_pdf", "first_error_line"]

TABLES_TEX = "tables.tex"
DOCUMENT = "tables_document"
WRAPPER = "\n".join(
    [
        r"% The document reports/tables.pdf is built from: reports/tables.tex in a two-column article.",
        r"\pdfinfoomitdate=1",
        r"\pdftrailerid{}",
        r"\pdfsuppressptexinfo=-1",
        r"\documentclass[twocolumn]{article}",
        r"\usepackage{booktabs}",
        r"\usepackage{array}",
        r"\usepackage{graphicx}",
        r"\begin{document}",
        r"\input{" + TABLES_TEX + "}",
        r"\end{document}",
        "",
    ]
)
_TIMEOUT_S = 300


class LatexBuildError(RuntimeError):
    """pdflatex could not compile the tables (the message names the log and its first error)."""


@dataclass(frozen=True)
class LatexPdf:
    """A compiled ``tables.pdf``: its bytes and pdflatex's log."""

    pdf: bytes
    log: str


def find_pdflatex() -> str | None:
    """The ``pdflatex`` executable on ``PATH``, None when there is none."""
    return shutil.which("pdflatex")


def first_error_line(log: str) -> str:
    """The first TeX error of a pdflatex log (a line starting with ``!``), with the ``l.<n>`` line after it."""
    lines = log.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("!"):
            where = next((ln.strip() for ln in lines[i + 1 : i + 8] if ln.startswith("l.")), "")
            return f"{line.strip()} ({where})" if where else line.strip()
    return "no '!' error line in the log"


def compile_tables_pdf(tex: str, pdflatex: str) -> LatexPdf:
    """Compile ``tex`` (the text of ``tables.tex``) inside :data:`WRAPPER`.

    Raises:
        LatexBuildError: pdflatex failed, timed out or wrote no PDF; the temporary folder is kept
            and the message names its log file and the first error line.
    """
    work = Path(tempfile.mkdtemp(prefix="umdepth-tables-"))
    (work / TABLES_TEX).write_text(tex, encoding="utf-8")
    (work / f"{DOCUMENT}.tex").write_text(WRAPPER, encoding="utf-8")
    log_path = work / f"{DOCUMENT}.log"
    cmd = [pdflatex, "-interaction=nonstopmode", "-halt-on-error", f"{DOCUMENT}.tex"]
    # No terminal: a TeX error that asks for input reads EOF and stops instead of waiting.
    env = {**os.environ, "SOURCE_DATE_EPOCH": "0", "FORCE_SOURCE_DATE": "1"}
    try:
        proc = subprocess.run(
            cmd, cwd=work, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        raise LatexBuildError(
            f"pdflatex on {TABLES_TEX} did not finish in {_TIMEOUT_S} s; log: {log_path} (folder kept)"
        ) from None
    except OSError as exc:
        raise LatexBuildError(f"pdflatex ({pdflatex}) could not run: {exc}") from None
    log = log_path.read_text(encoding="utf-8", errors="replace") if log_path.is_file() else proc.stdout
    pdf_path = work / f"{DOCUMENT}.pdf"
    if proc.returncode != 0 or not pdf_path.is_file():
        raise LatexBuildError(
            f"pdflatex failed on {TABLES_TEX} (exit status {proc.returncode}): {first_error_line(log)}; "
            f"log: {log_path} (folder kept)"
        )
    pdf = pdf_path.read_bytes()
    shutil.rmtree(work, ignore_errors=True)
    return LatexPdf(pdf, log)
