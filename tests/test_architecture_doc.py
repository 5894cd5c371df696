"""docs/architecture.md names every module, names no module that is gone, and its package table is true.

Matching rule. A *module table* is a Markdown table whose first header cell is ``module``; it belongs to
the package named, as one dotted name in backticks, by the nearest ``###`` heading above it (e.g.
``### `facemotion_runtime.writers```). Each row names one module by its first cell, the module's name
inside that package in backticks (```npz```), so the row stands for ``facemotion_runtime.writers.npz``.
Mentions in prose or in other tables do not count.

The modules that must be named: every ``*.py`` tracked by git under ``runtime/``, ``training/``,
``export/`` and ``benchmarks/`` except ``__init__.py`` and ``__main__.py``, by dotted name
(``runtime/facemotion_runtime/x.py`` is ``facemotion_runtime.x``). Each must be named exactly once, and
every named module must be one of them.

The *package table* (first header cell ``package``) gives each package's "may import" column; the project
packages in backticks there are the only ones its modules may import (import graph of
``test_import_graph``; a module belongs to the longest package of the table that contains it).
"""

from __future__ import annotations

import re
import subprocess
from collections import Counter
from pathlib import Path

from conftest import REPO
from test_import_graph import graph

DOC = REPO / "docs" / "architecture.md"
ROOTS = ("runtime", "training", "export", "benchmarks")
PROJECT = ("facemotion_runtime", "training", "export", "benchmarks")
_NAME = re.compile(r"^`([A-Za-z_][\w.]*)`$")


def tracked_modules(repo: Path = REPO) -> set[str]:
    """Dotted names of the tracked modules under :data:`ROOTS` (``__init__``/``__main__`` aside)."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "ls-files", "--", *ROOTS], check=True,
                             capture_output=True, text=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an sdist): the files on disk
        out = [str(p.relative_to(repo)) for r in ROOTS for p in (repo / r).rglob("*.py")]
    names = set()
    for rel in out:
        path = Path(rel)
        if path.suffix != ".py" or path.name in ("__init__.py", "__main__.py") or "__pycache__" in path.parts:
            continue
        parts = path.with_suffix("").parts
        if parts[0] == "runtime":
            parts = parts[1:]
        names.add(".".join(parts))
    return names


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def tables(text: str) -> list[tuple[str | None, list[str], list[list[str]]]]:
    """Every Markdown table: (the dotted package of the nearest ``###`` heading or None, header, rows)."""
    found, heading, lines, i = [], None, text.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            m = re.fullmatch(r"#{3}\s+`([\w.]+)`\s*", line)
            heading = m.group(1) if m else None
        if line.startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\|?[\s:|-]+\|?", lines[i + 1].strip()):
            header, rows, i = _cells(line), [], i + 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            found.append((heading, header, rows))
            continue
        i += 1
    return found


def named_modules(text: str) -> list[str]:
    """The modules the module tables name (dotted, with repeats), per the matching rule."""
    names = []
    for package, header, rows in tables(text):
        if header[0].lower() != "module":
            continue
        assert package, f"a module table without a ### `package` heading above it (header {header})"
        for row in rows:
            m = _NAME.match(row[0])
            assert m, f"row of {package} whose first cell is not one `name`: {row[0]!r}"
            names.append(f"{package}.{m.group(1)}")
    return names


def allowed_imports(text: str) -> dict[str, set[str]]:
    """Package -> the project packages its 'may import' cell names."""
    for _, header, rows in tables(text):
        if header[0].lower() == "package":
            col = [h.lower() for h in header].index("may import")
            out = {}
            for row in rows:
                pkg = _NAME.match(row[0]).group(1)
                out[pkg] = {n for n in re.findall(r"`([\w.]+)`", row[col]) if n.split(".")[0] in PROJECT}
            return out
    raise AssertionError("no package table (first header cell 'package')")


def missing_and_stale(text: str, modules: set[str]) -> tuple[list[str], list[str], list[str]]:
    named = named_modules(text)
    counts = Counter(named)
    return (sorted(modules - set(named)), sorted(set(named) - modules),
            sorted(n for n, c in counts.items() if c > 1))


def _owner(module: str, packages: set[str]) -> str | None:
    hits = [p for p in packages if module == p or module.startswith(p + ".")]
    return max(hits, key=len) if hits else None


def forbidden_imports(allowed: dict[str, set[str]], g: dict[str, set[str]]) -> list[str]:
    """Import edges ``a -> b`` between packages of the table that a's 'may import' does not name."""
    bad = []
    for a, targets in sorted(g.items()):
        pa = _owner(a, set(allowed))
        for b in sorted(targets):
            pb = _owner(b, set(allowed))
            if pa and pb and pa != pb and pb not in allowed[pa]:
                bad.append(f"{a} -> {b} ({pa} may not import {pb})")
    return bad


SAMPLE = """\
### `pkg`

| module | job |
|---|---|
| `a` | one |
| `gone` | was removed |
| `a` | twice |

Prose names `pkg.b`, which does not count.

### `pkg.sub`

| module | job |
|---|---|
| `c` | three |
"""


def test_the_rule_finds_missing_stale_and_repeated_names():
    missing, stale, repeated = missing_and_stale(SAMPLE, {"pkg.a", "pkg.b", "pkg.sub.c"})
    assert missing == ["pkg.b"]
    assert stale == ["pkg.gone"]
    assert repeated == ["pkg.a"]
    assert missing_and_stale(SAMPLE.replace("`gone`", "`b`").replace("| `a` | twice |\n", ""),
                             {"pkg.a", "pkg.b", "pkg.sub.c"}) == ([], [], [])


def test_the_rule_finds_a_forbidden_import():
    allowed = {"x": set(), "x.y": {"x"}, "z": {"x"}}
    g = {"x.y.m": {"x.n"}, "x.n": {"x.y.m"}, "z.k": {"x.y.m"}}
    assert forbidden_imports(allowed, g) == ["x.n -> x.y.m (x may not import x.y)",
                                             "z.k -> x.y.m (z may not import x.y)"]


def test_the_tracked_modules_are_found():
    mods = tracked_modules()
    assert {"facemotion_runtime.writers.npz", "training.data.synth.presets", "export.fused_graph",
            "benchmarks.run", "training.s2d.baselines._linear"} <= mods
    assert not any(m.endswith(("__init__", "__main__")) for m in mods)


def test_every_module_is_named_once_and_no_name_is_stale():
    missing, stale, repeated = missing_and_stale(DOC.read_text(), tracked_modules())
    assert (missing, stale, repeated) == ([], [], []), (
        f"docs/architecture.md: not named {missing}; named but not there {stale}; named twice {repeated}")


def test_packages_import_only_what_the_table_allows():
    allowed = allowed_imports(DOC.read_text())
    assert {"facemotion_runtime", "training", "training.data", "export", "benchmarks"} <= set(allowed)
    assert allowed["facemotion_runtime"] == set(), "the runtime may import no other project package"
    bad = forbidden_imports(allowed, graph())
    assert not bad, "imports the package table of docs/architecture.md does not allow:\n" + "\n".join(bad)
