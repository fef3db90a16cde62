"""The code dependencies of every stage of ``dvc.yaml``, derived from the import graph.

DVC cannot see Python imports, so each stage lists the source files it runs as ``deps``; a list kept
by hand drifts both ways (a table title re-training the graph, a stage missing a module it imports).
This module derives the list: starting from the stage's entry (``pipelines/<x>.py``, the module of
its ``cmd``), it follows every import of ours transitively, statically (:mod:`ast`, imports inside
functions included: the stages import lazily; nothing is imported, so no torch), and lists the
files, or a folder where every source file of the folder is imported.

A stage's code dependencies are what can change its outputs. One thing a stage imports cannot:
the validation a training run performs (:data:`EXCLUDED`): it scores the model under ``no_grad``
on the val split, restores the RNG and logs the numbers; the weights are the same with or without it.
Its evaluation code is therefore not a training dependency (editing the depth protocol re-runs the
``evaluate`` stages, not the training). The stage identity of a resumed run
(:mod:`umdepth.stages.identity`) still covers it: that guards a checkpoint, not the outputs.

``python -m umdepth.stages.graph`` rewrites the code deps of ``dvc.yaml`` in place (its comments,
data deps and params kept); ``--check`` exits 1 naming every stage whose list differs.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from collections.abc import Iterable, Mapping
from functools import lru_cache
from pathlib import Path

__all__ = [
    "EXCLUDED",
    "OUR_PACKAGES",
    "module_file",
    "imports_of",
    "closure",
    "why",
    "code_deps",
    "stage_entry",
    "update_dvc_yaml",
    "main",
]

#: Top-level packages of our code (the library and the stage entries).
OUR_PACKAGES = ("umdepth", "pipelines")

#: Modules a stage imports that cannot change its outputs, per stage entry, with the reason; they
#: and whatever only they import are left out of the stage's deps.
_VALIDATION = "validation during training is scored under no_grad and logged; the weights do not depend on it"
EXCLUDED: Mapping[str, Mapping[str, str]] = {
    entry: {"umdepth.training.validation": _VALIDATION}
    for entry in (
        "pipelines.train_teacher",
        "pipelines.train_student",
        "pipelines.train_odometry",
        "pipelines.train_cityscapes",
    )
}

_ROOT = Path(__file__).resolve().parents[2]


def module_file(name: str, root: Path = _ROOT) -> Path | None:
    """The source file of module ``name`` (``a/b.py`` or ``a/b/__init__.py``), None if not ours / absent."""
    if name.split(".")[0] not in OUR_PACKAGES:
        return None
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


@lru_cache(maxsize=None)
def imports_of(name: str, root: Path = _ROOT) -> frozenset[str]:
    """Our modules that module ``name`` imports anywhere in its source (parent packages included)."""
    path = module_file(name, root)
    if path is None:
        return frozenset()
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _package_of(name, path)
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            lazy = _lazy_exports(mod, root)
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names if module_file(f"{mod}.{a.name}", root)]
            targets += [f"{mod}.{lazy[a.name]}" for a in node.names if a.name in lazy]
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args
        ):
            arg = node.args[0]  # a computed name is a package's lazy export: resolved where it is imported (above)
            targets = [arg.value] if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else []
        for t in targets:
            found.update(p for p in _parents(t) if module_file(p, root))
    found.discard(name)
    return frozenset(found)


@lru_cache(maxsize=None)
def _lazy_exports(package: str, root: Path = _ROOT) -> dict[str, str]:
    """``{name: submodule}`` of a package that exports names lazily (a module-level ``_EXPORTS`` dict
    read by its ``__getattr__``): ``from umdepth.reporting import build_report`` imports ``.build``."""
    path = module_file(package, root)
    if path is None or path.name != "__init__.py":
        return {}
    for node in ast.parse(path.read_text()).body:
        if (
            isinstance(node, ast.Assign)
            and any(getattr(t, "id", None) == "_EXPORTS" for t in node.targets)
            and isinstance(node.value, ast.Dict)
        ):
            return {
                k.value: v.value
                for k, v in zip(node.value.keys, node.value.values)
                if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)
            }
    return {}


def why(entry: str, target: str, excluded: Iterable[str] = (), root: Path = _ROOT) -> list[str] | None:
    """One import chain from ``entry`` to ``target`` (for ``--why``), None if it does not import it."""
    skip, parent, todo = set(excluded), {entry: ""}, [entry]
    while todo:
        mod = todo.pop(0)
        if mod == target:
            chain = [mod]
            while parent[chain[-1]]:
                chain.append(parent[chain[-1]])
            return chain[::-1]
        for nxt in sorted(imports_of(mod, root)):
            if nxt not in parent and nxt not in skip:
                parent[nxt] = mod
                todo.append(nxt)
    return None


def closure(entry: str, excluded: Iterable[str] = (), root: Path = _ROOT) -> set[str]:
    """``entry`` and every module of ours it imports transitively, not descending into ``excluded``."""
    skip = set(excluded)
    seen: set[str] = set()
    todo = [entry]
    while todo:
        mod = todo.pop()
        if mod in seen or mod in skip:
            continue
        seen.add(mod)
        todo.extend(imports_of(mod, root))
    return seen


def _data_files(path: Path) -> list[Path]:
    """Package data a module reads: files beside it (not Python) whose name its source spells out."""
    text = path.read_text()
    return [p for p in path.parent.iterdir() if p.is_file() and p.suffix != ".py" and f'"{p.name}"' in text]


def _all_sources(folder: Path) -> set[Path]:
    return {
        p
        for p in folder.rglob("*")
        if p.is_file()
        and "__pycache__" not in p.parts
        and (p.suffix == ".py" or p.suffix in (".yaml", ".yml", ".json"))
    }


def code_deps(entry: str, root: Path = _ROOT) -> list[str]:
    """The code deps of the stage run as ``python -m <entry>``: repository-relative files, or folders
    all of whose files are imported (package data included), sorted."""
    files: set[Path] = set()
    for mod in closure(entry, EXCLUDED.get(entry, {}), root):
        path = module_file(mod, root)
        assert path is not None
        files.add(path)
        files.update(_data_files(path))
    out: set[Path] = set(files)
    # fold complete folders, deepest first, so a complete parent absorbs its complete children
    folders = sorted({p.parent for p in files if p.parent != root}, key=lambda f: -len(f.parts))
    for folder in folders:
        while folder != root and folder.parent != root and _all_sources(folder.parent) <= files:
            folder = folder.parent
        if _all_sources(folder) <= files:
            out = {p for p in out if folder not in p.parents and p != folder}
            out.add(folder)
    # a folder inside another kept folder is redundant
    kept = {p for p in out if not any(q != p and q in p.parents for q in out)}
    return sorted(p.relative_to(root).as_posix() for p in kept)


_ENTRY = re.compile(r"python -m (pipelines\.\w+)")


def stage_entry(cmd: str) -> str | None:
    """The entry module of a stage's ``cmd`` (``python -m pipelines.train_student ...``), None if none."""
    m = _ENTRY.search(cmd)
    return m.group(1) if m else None


def _is_code(dep: str) -> bool:
    return dep.split("/")[0] in OUR_PACKAGES


def update_dvc_yaml(text: str, root: Path = _ROOT) -> str:
    """``dvc.yaml`` text with each stage's code deps replaced by :func:`code_deps` of its entry.

    The code deps come first in a stage's ``deps``, then its data deps in their order; comments,
    params and outs are kept as they are.
    """
    lines = text.splitlines(keepends=True)
    out: list[str] = []
    cmd: str | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        m = re.match(r"^\s+cmd:\s*(.*)$", line)
        if m:
            cmd = m.group(1)
        d = re.match(r"^(\s+)deps:\s*$", line)
        if not d or cmd is None or stage_entry(cmd) is None:
            out.append(line)
            i += 1
            continue
        out.append(line)
        i += 1
        item_pad = None
        data: list[str] = []
        while i < len(lines):
            item = re.match(r"^(\s+)- (\S.*?)\s*$", lines[i])
            if (
                not item
                or len(item.group(1)) <= len(d.group(1))
                or (item_pad is not None and item.group(1) != item_pad)
            ):
                break
            item_pad = item.group(1)
            if not _is_code(item.group(2)):
                data.append(lines[i])
            i += 1
        pad = item_pad or d.group(1) + "  "
        out.extend(f"{pad}- {dep}\n" for dep in code_deps(stage_entry(cmd), root))  # type: ignore[arg-type]
        out.extend(data)
        cmd = None
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m umdepth.stages.graph", description="derive the code deps of dvc.yaml from the import graph"
    )
    p.add_argument("--dvc-yaml", default=str(_ROOT / "dvc.yaml"))
    p.add_argument(
        "--check", action="store_true", help="exit 1 if dvc.yaml differs from the derived deps (write nothing)"
    )
    p.add_argument(
        "--why",
        nargs=2,
        metavar=("ENTRY", "MODULE"),
        help="print one import chain from a stage entry (pipelines.x) to a module",
    )
    a = p.parse_args(argv)
    if a.why:
        chain = why(a.why[0], a.why[1], EXCLUDED.get(a.why[0], {}))
        print(" -> ".join(chain) if chain else f"{a.why[0]} does not import {a.why[1]}")
        return 0
    path = Path(a.dvc_yaml)
    text = path.read_text()
    new = update_dvc_yaml(text)
    if a.check:
        if new != text:
            import difflib

            sys.stdout.writelines(
                difflib.unified_diff(text.splitlines(True), new.splitlines(True), str(path), "derived")
            )
            return 1
        return 0
    if new != text:
        path.write_text(new)
        print(f"{path}: code deps updated")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
