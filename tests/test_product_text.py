"""The product's text speaks of the product.

- No tracked file uses the vocabulary of the work that produced it (work sessions, their leads, briefs,
  helpers, tickets, numbered issues): code, docs, params and profiles describe what the code does and why.
  The allow-list holds real API names (``distributed.session``) and ordinary English ("leads to").
- A reference to an entry of ``docs/decisions.md`` / ``docs/performance.md`` by its quoted title
  (``docs/decisions.md, "OpenMP"``) finds a heading that contains the title.
- The README's equation table maps each of the paper's 22 equations to the function that implements it,
  and each named function exists and cites its equation in its docstring.
"""

from __future__ import annotations

import importlib
import inspect
import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
THIS_FILE = "tests/test_product_text.py"
#: third-party files shipped as they are (minified JavaScript with its own vocabulary)
VENDORED = ("dvc_plots/vendor/",)

#: what the product must not say about itself
PROCESS_WORDS = re.compile(
    r"\bsessions?\b|\bleads?\b|\bissues?\s+\d|\bbriefs?\b|\bhelpers?\b|\btickets?\b",
    re.IGNORECASE,
)
#: real names and ordinary English that contain those words
ALLOWED = re.compile(
    r"\bdistributed\.session\b"  # the API: ``with distributed.session("cuda") as world``
    r"|\bdef session\("  # its definition
    r"|\bsession\(\""  # its docstring's example call
    r"|^\s*\"session\",\s*$"  # its entry in ``__all__``
    r"|\blead(s|ing)? to\b",  # "this leads to ..."
    re.IGNORECASE,
)

N_EQUATIONS = 22
#: a citation in a docstring: ``eq. (9)``, ``eqs. (13)-(14)``, ``eqs. (19) / (21)``, ``eqs. (9) and (17)``
CITATION = re.compile(r"\beqs?\.\s*(\(\d+\)(?:\s*(?:-|–|,|/|and|or)\s*\(\d+\))*)", re.IGNORECASE)
TABLE_ROW = re.compile(r"^\|\s*\((\d+)\)\s*\|(.*)\|\s*$")
FUNCTION_NAME = re.compile(r"`(umdepth(?:\.\w+)+)`")
NO_IMPLEMENTATION = "no implementation"
#: ``docs/decisions.md, "Title"`` (also ``decisions.md, "Title"`` and ``performance.md``), the title in straight quotes
DOC_REFERENCE = re.compile(r'\b(decisions|performance)\.md,\s*"([^"]+)"')


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return [f for f in out.decode().split("\0") if f and f != THIS_FILE and not f.startswith(VENDORED)]


def process_vocabulary(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every line that uses process vocabulary outside the allow-list."""
    hits = []
    for number, line in enumerate(text.splitlines(), 1):
        words = [m for m in PROCESS_WORDS.finditer(line)]
        if not words:
            continue
        allowed_spans = [m.span() for m in ALLOWED.finditer(line)]
        if any(not any(a <= m.start() < b for a, b in allowed_spans) for m in words):
            hits.append((number, line.strip()))
    return hits


def cited_equations(doc: str) -> set[int]:
    """Equation numbers a docstring cites, ranges expanded (``(13)-(14)`` -> {13, 14})."""
    cited: set[int] = set()
    for match in CITATION.finditer(doc):
        numbers = [int(n) for n in re.findall(r"\((\d+)\)", match.group(1))]
        separators = re.findall(r"\)\s*(-|–|,|/|and|or)\s*\(", match.group(1))
        cited.update(numbers)
        for (low, high), sep in zip(zip(numbers, numbers[1:]), separators):
            if sep in ("-", "–"):
                cited.update(range(low, high + 1))
    return cited


def resolve(dotted: str) -> object:
    """The object named ``package.module.attr[.attr]``: the longest importable module, then attributes."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


def equation_table() -> dict[int, str]:
    """``{equation: the rest of its README row}``, from the README's equation table."""
    rows: dict[int, str] = {}
    for line in (REPO / "README.md").read_text(encoding="utf-8").splitlines():
        match = TABLE_ROW.match(line)
        if match:
            number = int(match.group(1))
            assert number not in rows, f"README.md: equation ({number}) has two rows in the equation table"
            rows[number] = match.group(2)
    return rows


# ---- the checker itself -----------------------------------------------------------------------------------


def test_the_vocabulary_check_flags_process_words_and_keeps_api_names():
    flagged = "as session 4 measured\nthe lead's stage names\nissue 8, case 3\nper the brief\nthe data helper's job"
    assert [n for n, _ in process_vocabulary(flagged)] == [1, 2, 3, 4, 5]
    allowed = (
        'with distributed.session("cuda") as world:\ndef session(device):\n    "session",\n'
        "a large step leads to divergence\nmonodepth2 issue #303\nthreads spin briefly"
    )
    assert process_vocabulary(allowed) == []
    # an allowed name on a line does not excuse another word on it
    assert process_vocabulary("distributed.session, as the lead said") != []


def test_citations_expand_ranges_and_lists():
    assert cited_equations("``(D+, D-)`` of eqs. (13)-(14) at each anchor") == {13, 14}
    assert cited_equations("Probability-weighted bin centres, eqs. (19) / (21)") == {19, 21}
    assert cited_equations("Term weights of eqs. (9) and (17)") == {9, 17}
    assert cited_equations("Eq. (22): D = ...") == {22}
    assert cited_equations("Teacher-student consistency (eqs. (7)-(9))") == {7, 8, 9}
    assert cited_equations("no citation (7) here") == set()


# ---- the repository ---------------------------------------------------------------------------------------


def test_no_tracked_file_speaks_of_the_process():
    hits = []
    for name in tracked_files():
        path = REPO / name
        if not path.is_file():  # deleted in the working tree
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # binary files hold no prose
            continue
        hits += [f"{name}:{number}: {line[:160]}" for number, line in process_vocabulary(text)]
    assert not hits, "process vocabulary in tracked files (say what the product does instead):\n" + "\n".join(hits)


def test_readme_maps_every_equation_to_a_row():
    rows = equation_table()
    assert sorted(rows) == list(range(1, N_EQUATIONS + 1)), f"README.md equation table has rows for {sorted(rows)}"
    for number, row in rows.items():
        assert FUNCTION_NAME.search(row) or NO_IMPLEMENTATION in row.lower(), (
            f"README.md equation ({number}): name its function (`umdepth.module.function`) or say '{NO_IMPLEMENTATION}'"
        )


@pytest.mark.parametrize("number", range(1, N_EQUATIONS + 1))
def test_each_function_of_the_equation_table_exists_and_cites_its_equation(number):
    row = equation_table().get(number, "")
    for name in FUNCTION_NAME.findall(row):
        try:
            obj = resolve(name)
        except (ModuleNotFoundError, AttributeError) as exc:
            pytest.fail(f"README.md equation ({number}): {name} is not importable ({exc})")
        doc = inspect.getdoc(obj) or ""
        assert number in cited_equations(doc), (
            f"README.md equation ({number}): the docstring of {name} does not cite eq. ({number}) "
            f"(it cites {sorted(cited_equations(doc)) or 'nothing'})"
        )


def test_references_to_doc_entries_name_existing_headings():
    headings = {
        doc: [
            line.lstrip("#").strip()
            for line in (REPO / "docs" / f"{doc}.md").read_text(encoding="utf-8").splitlines()
            if line.startswith("#")
        ]
        for doc in ("decisions", "performance")
    }
    missing = []
    for name in tracked_files():
        path = REPO / name
        if not path.is_file() or name.startswith("docs/"):
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            for doc, title in DOC_REFERENCE.findall(line):
                if not any(title in heading for heading in headings[doc]):
                    missing.append(f'{name}:{number}: docs/{doc}.md has no heading with "{title}"')
    assert not missing, "\n".join(missing)
