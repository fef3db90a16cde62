"""tables.tex as a fragment that fits a two-column article, and tables.pdf: compiled by pdflatex when it is
installed (no overfull box, the same bytes twice), skipped with one line when it is not, and a pdflatex
failure that stops the build before any report file is replaced."""

from __future__ import annotations

import re
import shutil
import stat
from pathlib import Path

import pytest

from tests.test_reporting import tree  # noqa: F401  (the module-scoped artifacts tree, shared)
from umdepth.reporting import build as build_mod
from umdepth.reporting.build import build_report
from umdepth.reporting.latex_pdf import WRAPPER, LatexBuildError, compile_tables_pdf, first_error_line
from umdepth.reporting.mapping import TABLES, ReportMapping
from umdepth.reporting.paper_tex import find_tables
from umdepth.reporting.tables import latex_caption

PDFLATEX = shutil.which("pdflatex")
needs_pdflatex = pytest.mark.skipif(PDFLATEX is None, reason="pdflatex not installed (.ci/run installs it)")


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_captions_drop_the_table_number_and_keep_the_label(tree):  # noqa: F811
    root, _, result = tree
    tex = (root / "reports/tables.tex").read_text()
    head = [ln for ln in tex.splitlines() if ln.startswith("%")][:6]
    assert any("A fragment to \\input{tables.tex}" in ln for ln in head)
    assert any("\\documentclass[twocolumn]{article}" in ln for ln in head)
    tables = find_tables(tex)
    assert [t.label for t in tables] == [f"tab:umdepth_{t.spec.id}" for t in result.tables] + ["tab:umdepth_claims"]
    captions = {t.label: t.caption for t in tables}
    assert captions["tab:umdepth_I"] == "KITTI depth (Eigen split)"
    assert captions["tab:umdepth_IV"] == "ablations (KITTI)"
    assert not any(c.startswith("Table ") for c in captions.values())
    assert latex_caption(TABLES["III"].title) == "KITTI Odometry, sequences 09 / 10"
    assert latex_caption(TABLES["regions"].title) == TABLES["regions"].title  # no number to drop
    # every table, the claims' too, is full width and goes through the shrink-to-fit box
    assert tex.count("\\begin{table*}") == len(result.tables) + 1 == tex.count("\\umdepthfit{\\begin{tabular}")


@needs_pdflatex
def test_tables_pdf_fits_a_two_column_page_without_overfull_boxes(tree, tmp_path):  # noqa: F811
    root, mapping, result = tree
    pdf = root / "reports/tables.pdf"
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf in result.files
    log = result.latex_log
    assert log is not None and "Output written on tables_document.pdf" in log
    assert re.findall(r"^Overfull \\hbox.*$", log, flags=re.M) == []
    assert "Overfull" not in log
    assert "`tables.pdf`" in (root / "reports/README.md").read_text()
    # the same tables give the same PDF bytes (no date, no trailer id)
    again = build_report(mapping, root / "artifacts", tmp_path / "again")
    assert (tmp_path / "again/tables.pdf").read_bytes() == pdf.read_bytes() and again.latex_log is not None


@needs_pdflatex
def test_wide_table_is_shrunk_to_the_text_width():
    """A tabular twice the text width compiles without an overfull box; a narrow one keeps its size."""
    cells = " & ".join(["0.123 $\\pm$ 0.004"] * 14)
    fragment = "\n".join(
        [
            *[ln for ln in build_mod.render_latex([], []).splitlines() if not ln.startswith("%")],
            r"\begin{table*}[t]\centering\scriptsize\caption{wide}",
            r"\umdepthfit{\begin{tabular}{" + "r" * 14 + "}" + cells + r" \\ \end{tabular}}",
            r"\end{table*}",
            r"\begin{table*}[t]\centering\scriptsize\caption{narrow}",
            r"\umdepthfit{\begin{tabular}{rr}1 & 2 \\ \end{tabular}}",
            r"\end{table*}",
        ]
    )
    out = compile_tables_pdf(fragment, PDFLATEX)
    assert "Overfull" not in out.log and out.pdf[:5] == b"%PDF-"
    raw = fragment.replace(r"\umdepthfit{\begin{tabular}{" + "r" * 14, r"{\begin{tabular}{" + "r" * 14)
    assert "Overfull \\hbox" in compile_tables_pdf(raw, PDFLATEX).log  # the box is what makes it fit


def test_without_pdflatex_the_build_skips_the_pdf_with_one_line(tree, tmp_path, monkeypatch, capsys):  # noqa: F811
    root, mapping, _ = tree
    monkeypatch.setattr(build_mod, "find_pdflatex", lambda: None)
    out = tmp_path / "r"
    out.mkdir()
    (out / "tables.pdf").write_bytes(b"%PDF- of an earlier build")
    capsys.readouterr()
    result = build_report(mapping, root / "artifacts", out)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "pdflatex" in ln]
    assert lines == [
        f"report: pdflatex not on PATH, {out / 'tables.pdf'} not built"
        " (the previous one removed: it would not match tables.tex)"
    ]
    assert not (out / "tables.pdf").exists() and result.latex_log is None
    assert (out / "tables.tex").is_file() and (out / "metrics.json").is_file()


def _fake_pdflatex(folder: Path, body: str) -> str:
    """An executable named pdflatex that writes ``body`` as the document's log and exits 1."""
    exe = folder / "pdflatex"
    exe.write_text(f"#!/bin/sh\ncat > tables_document.log <<'EOF'\n{body}\nEOF\nexit 1\n")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return str(exe)


def test_a_failing_pdflatex_fails_the_build_and_keeps_the_previous_report(tree, tmp_path, monkeypatch):  # noqa: F811
    root, mapping, _ = tree
    out = tmp_path / "r"
    only_iv = ReportMapping(tuple(r for r in mapping.rows if r.table == "IV"))
    monkeypatch.setattr(build_mod, "find_pdflatex", lambda: None)
    build_report(only_iv, root / "artifacts", out)
    before = _files(out)
    assert "tables.md" in before and "metrics.json" in before
    log = "This is pdfTeX\n(./tables.tex\n! Undefined control sequence.\nl.42 \\nosuchmacro\n\n! Emergency stop."
    monkeypatch.setattr(build_mod, "find_pdflatex", lambda: _fake_pdflatex(tmp_path, log))
    with pytest.raises(LatexBuildError) as err:
        build_report(mapping, root / "artifacts", out)  # a different report: every file would change
    msg = str(err.value)
    assert "! Undefined control sequence. (l.42 \\nosuchmacro)" in msg and "exit status 1" in msg
    log_path = Path(re.search(r"log: (\S+tables_document\.log)", msg).group(1))
    assert log_path.read_text().startswith("This is pdfTeX")  # kept for inspection
    assert (log_path.parent / "tables.tex").read_text().startswith("% Generated by `umdepth report build`")
    assert _files(out) == before
    shutil.rmtree(log_path.parent)


def test_cli_build_exits_2_naming_the_log_when_pdflatex_fails(tree, tmp_path, monkeypatch, capsys):  # noqa: F811
    from umdepth.cli import main

    root, _, _ = tree
    monkeypatch.setattr(build_mod, "find_pdflatex", lambda: _fake_pdflatex(tmp_path, "! LaTeX Error: oops."))
    args = ["report", "build", "--artifacts", str(root / "artifacts"), "--out", str(tmp_path / "out")]
    assert main([*args, "--params", str(tmp_path / "absent.yaml")]) == 2
    err = capsys.readouterr().err
    assert "! LaTeX Error: oops." in err and "tables_document.log" in err and "is unchanged" in err
    assert not (tmp_path / "out").exists()
    shutil.rmtree(Path(re.search(r"log: (\S+)tables_document\.log", err).group(1)))


@needs_pdflatex
def test_a_real_latex_error_is_reported_with_its_line(tmp_path):
    with pytest.raises(LatexBuildError, match=r"! Undefined control sequence\. \(l\.2 .*\\nosuchmacro") as err:
        compile_tables_pdf("% one line\n\\nosuchmacro\n", PDFLATEX)
    shutil.rmtree(Path(re.search(r"log: (\S+)tables_document\.log", str(err.value)).group(1)))


def test_first_error_line_and_the_wrapper():
    log = "(./a.tex\nOverfull \\hbox (1pt too wide)\n! Missing $ inserted.\n<inserted text>\nl.7 a_b\n! Other."
    assert first_error_line(log) == "! Missing $ inserted. (l.7 a_b)"
    assert first_error_line("no errors here") == "no '!' error line in the log"
    assert "\\documentclass[twocolumn]{article}" in WRAPPER and "\\input{tables.tex}" in WRAPPER
    assert all(f"\\usepackage{{{p}}}" in WRAPPER for p in ("booktabs", "array", "graphicx"))
