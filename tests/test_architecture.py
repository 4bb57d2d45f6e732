"""Architecture rules of the package, checked on the source with ``ast``.

The modules are never imported: every ``.py`` file of the package is parsed and
every import statement in it is collected (module level, inside functions and
methods, inside ``if TYPE_CHECKING:`` blocks; absolute and relative).  A
module's layer is derived from its dotted name alone, so nothing here is kept
per file: a new module lands in its layer by where it lives.

A layer's public API is its package (``cisopt.model``), plus its plotting
module (``cisopt.model.plot``, ``cisopt.region.plot``: figures are kept out of
the package so that importing a layer never imports matplotlib).

Layers, lowest first (see :func:`layer_of`)::

    0 base        cisopt, cisopt.<any other top-level module>, cisopt.data
    1 model       cisopt.model(.*)        physics
    2 region      cisopt.region(.*)
    3 projection  cisopt.projection(.*)
    4 envs        cisopt.envs(.*)         (source folder envs/)
    5 agents      cisopt.agents(.*)
    6 baselines   cisopt.baselines(.*)    (source folder baselines/)
    7 benchmark   cisopt.benchmark(.*)
    8 testing     cisopt.testing
    9 cli         cisopt.cli, cisopt.__main__
"""

from __future__ import annotations

import ast
import os
import tomllib
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP = "cisopt"

# Rank of each layer, keyed by the second component of the dotted name
# (``cisopt.<key>...``).  Any other top-level name is base (rank 0).
LAYER_RANKS: dict[str, int] = {
    "data": 0,
    "model": 1,
    "region": 2,
    "projection": 3,
    "envs": 4,
    "agents": 5,
    "baselines": 6,
    "benchmark": 7,
    "testing": 8,
    "cli": 9,
    "__main__": 9,
}
LAYER_NAMES = ["base", "model", "region", "projection", "envs", "agents", "baselines",
               "benchmark", "testing", "cli"]

PHYSICS_FORBIDDEN = ("torch", "stable_baselines3", "gymnasium", "matplotlib")
PROJECTION_FORBIDDEN = ("gymnasium", "stable_baselines3")
PLOT_LAYERS = range(1, 7)


# ----------------------------------------------------------------------------- checker


@dataclass(frozen=True)
class Import:
    """One imported module (and the names taken from it) of one import statement."""

    file: str  # path relative to the scanned root
    line: int
    importer: str  # dotted name of the importing module
    imported: str  # dotted name of the imported module (a repo module where one fits)
    names: tuple[str, ...] = ()  # names taken by ``from imported import ...``

    def __str__(self) -> str:
        what = f" ({', '.join(self.names)})" if self.names else ""
        return f"{self.file}:{self.line}  {self.importer} -> {self.imported}{what}"


def package_dirs(root: Path) -> dict[str, str]:
    """Package name -> source folder, from ``[tool.setuptools.package-dir]``."""
    pyproject = root / "pyproject.toml"
    dirs: dict[str, str] = {}
    if pyproject.is_file():
        with pyproject.open("rb") as fh:
            conf = tomllib.load(fh)
        dirs = dict(conf.get("tool", {}).get("setuptools", {}).get("package-dir", {}))
    dirs.setdefault(TOP, TOP)
    return dirs


def discover(root: Path, dirs: dict[str, str]) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` under each package folder.

    ``cisopt/x/y.py`` -> ``cisopt.x.y``, ``cisopt/x/__init__.py`` -> ``cisopt.x``,
    ``envs/w.py`` -> ``cisopt.envs.w`` (by the package-dir map).  Symlinked folders
    are not followed, and a name found twice keeps its first file.
    """
    modules: dict[str, Path] = {}
    for pkg, rel in sorted(dirs.items()):
        base = root / rel if rel else root
        if not base.is_dir():
            continue
        for dirpath, dirnames, filenames in os.walk(base):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            here = Path(dirpath)
            parts = pkg.split(".") + list(here.relative_to(base).parts)
            if here != base and not (here / "__init__.py").is_file():
                dirnames[:] = []  # a data folder (no __init__.py): no modules below
                continue
            for fname in sorted(filenames):
                if not fname.endswith(".py"):
                    continue
                stem = fname[:-3]
                name = ".".join(parts if stem == "__init__" else [*parts, stem])
                modules.setdefault(name, here / fname)
    return modules


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _resolve_relative(importer: str, node: ast.ImportFrom, modules: dict[str, Path]) -> str:
    if not node.level:
        return node.module or ""
    parts = importer.split(".")
    if not _is_package(importer, modules):
        parts = parts[:-1]
    if node.level > 1:
        parts = parts[: len(parts) - (node.level - 1)]
    if node.module:
        parts = [*parts, *node.module.split(".")]
    return ".".join(parts)


def attribute_names(path: Path) -> set[str]:
    """Names a package ``__init__`` binds to objects taken from its submodules.

    ``from cisopt.model.simulate import simulate`` in ``cisopt/model/__init__.py``
    rebinds ``cisopt.model.simulate`` to the function: ``from cisopt.model import
    simulate`` then imports the function, not the submodule.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {alias.asname or alias.name for node in tree.body if isinstance(node, ast.ImportFrom)
            for alias in node.names}


def collect_imports(root: Path, modules: dict[str, Path]) -> list[Import]:
    """Every import statement anywhere in every module, resolved to dotted names."""
    found: list[Import] = []
    bound = {name: attribute_names(path) for name, path in modules.items()
             if path.name == "__init__.py"}
    for importer, path in sorted(modules.items()):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = path.relative_to(root).as_posix()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    found.append(Import(rel, node.lineno, importer, alias.name))
            elif isinstance(node, ast.ImportFrom):
                base = _resolve_relative(importer, node, modules)
                plain: list[str] = []
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if (alias.name != "*" and sub in modules
                            and alias.name not in bound.get(base, set())):
                        found.append(Import(rel, node.lineno, importer, sub))
                    else:
                        plain.append(alias.name)
                if plain:
                    found.append(Import(rel, node.lineno, importer, base, tuple(plain)))
    found.sort(key=lambda imp: (imp.file, imp.line, imp.imported))
    return found


def is_ours(name: str) -> bool:
    return name == TOP or name.startswith(TOP + ".")


def layer_of(name: str) -> int:
    """Rank of a cisopt module, from its dotted name."""
    parts = name.split(".")
    if len(parts) < 2:
        return 0
    return LAYER_RANKS.get(parts[1], 0)


def entry_point(name: str) -> str:
    """The public module of ``name``'s layer: ``cisopt.<second component>``."""
    return ".".join(name.split(".")[:2])


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def top_name(name: str) -> str:
    return name.split(".")[0]


def last_name(name: str) -> str:
    return name.split(".")[-1]


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def is_plot_module(name: str) -> bool:
    return last_name(name) == "plot"


# Rules: each returns the offending imports (empty when the rule holds).


def rule_layers(imports: list[Import]) -> list[Import]:
    """Rule 1: a module imports cisopt modules of its own rank or lower only."""
    return [i for i in imports
            if is_ours(i.imported) and layer_of(i.imported) > layer_of(i.importer)]


def rule_public_api(imports: list[Import]) -> list[Import]:
    """Rule 2: across layers, import the layer's package, and no ``_private`` name."""
    bad = []
    for i in imports:
        if not is_ours(i.imported) or layer_of(i.imported) == layer_of(i.importer):
            continue
        public = {entry_point(i.imported), entry_point(i.imported) + ".plot"}
        through_submodule = layer_of(i.imported) != 0 and i.imported not in public
        private = any(is_private(p) for p in i.imported.split(".")[1:]) or any(
            is_private(n) for n in i.names)
        if through_submodule or private:
            bad.append(i)
    return bad


def import_graph(imports: list[Import], modules: dict[str, Path]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for i in imports:
        if i.imported in modules and i.imported != i.importer:
            graph[i.importer].add(i.imported)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's SCCs (iterative), each sorted; only those with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    sccs: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    scc = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        scc.append(member)
                        if member == node:
                            break
                    if len(scc) > 1:
                        sccs.append(sorted(scc))
    return sorted(sccs)


def _shortest_cycle(graph: dict[str, set[str]], start: str, scc: set[str]) -> list[str]:
    parent: dict[str, str] = {}
    queue = deque([start])
    seen = {start}
    while queue:
        node = queue.popleft()
        for child in sorted(graph[node] & scc):
            if child == start:
                path = [node]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if child not in seen:
                seen.add(child)
                parent[child] = node
                queue.append(child)
    return []


def rule_no_cycles(imports: list[Import], modules: dict[str, Path]) -> list[str]:
    """Rule 3: one report per distinct cycle, ``a -> b -> a`` and where each edge is."""
    graph = import_graph(imports, modules)
    where: dict[tuple[str, str], list[str]] = {}
    for i in imports:
        where.setdefault((i.importer, i.imported), []).append(f"{i.file}:{i.line}")
    reports: list[str] = []
    seen: set[tuple[str, ...]] = set()
    for scc in strongly_connected(graph):
        members = set(scc)
        for start in scc:
            cycle = _shortest_cycle(graph, start, members)
            ring = cycle[:-1]
            pivot = ring.index(min(ring))
            key = tuple(ring[pivot:] + ring[:pivot])
            if key in seen:
                continue
            seen.add(key)
            edges = [f"      {a} -> {b} at {', '.join(where[(a, b)])}"
                     for a, b in zip(key, (*key[1:], key[0]), strict=True)]
            reports.append(" -> ".join((*key, key[0])) + "\n" + "\n".join(edges))
    return reports


def rule_plotting_apart(imports: list[Import]) -> list[Import]:
    """Rule 4: non-plot modules of layers 1-6 import no matplotlib and no plot module."""
    bad = []
    for i in imports:
        if layer_of(i.importer) not in PLOT_LAYERS or is_plot_module(i.importer):
            continue
        imported = i.imported
        if (top_name(imported) == "matplotlib"
                or (is_ours(imported) and is_plot_module(imported))
                or within(imported, "cisopt.benchmark.figures")):
            bad.append(i)
    return bad


def rule_forbidden(imports: list[Import], rank: int, forbidden: tuple[str, ...],
                   allow_plot: bool = False) -> list[Import]:
    """Modules of layer ``rank`` import none of the ``forbidden`` distributions."""
    return [i for i in imports
            if layer_of(i.importer) == rank and is_ours(i.importer)
            and not (allow_plot and is_plot_module(i.importer))
            and top_name(i.imported) in forbidden]


def rule_no_cli(imports: list[Import]) -> list[Import]:
    """Rule 7: only ``cisopt.__main__`` (and the CLI itself) imports ``cisopt.cli``."""
    return [i for i in imports
            if within(i.imported, "cisopt.cli")
            and i.importer != "cisopt.__main__" and not within(i.importer, "cisopt.cli")]


def report(title: str, offenders: list) -> None:
    """Fail with every offender on its own line (no traceback: the list is the message)."""
    if offenders:
        lines = "\n".join(f"  {o}" for o in offenders)
        pytest.fail(f"{title}: {len(offenders)} violation(s)\n{lines}", pytrace=False)


@dataclass(frozen=True)
class Scan:
    modules: dict[str, Path]
    imports: list[Import]


def scan(root: Path) -> Scan:
    modules = discover(root, package_dirs(root))
    return Scan(modules, collect_imports(root, modules))


@pytest.fixture(scope="module")
def repo() -> Scan:
    return scan(ROOT)


# ----------------------------------------------------------------------------- rules


def test_checker_sees_the_whole_package(repo: Scan) -> None:
    dirs = package_dirs(ROOT)
    for pkg in dirs:
        assert pkg in repo.modules, f"no {pkg} found under {dirs[pkg]}/"
    assert not any(top_name(m) != TOP for m in repo.modules), "a module outside cisopt"
    ours = [i for i in repo.imports if is_ours(i.imported)]
    assert ours, "no cisopt imports found at all: the checker is broken"


def test_layers_point_one_way(repo: Scan) -> None:
    report("Rule 1, a module imports cisopt modules of its own layer or lower only "
           f"({' < '.join(LAYER_NAMES)})", rule_layers(repo.imports))


def test_public_api_across_layers(repo: Scan) -> None:
    report("Rule 2, across layers import the layer's package (from cisopt.model import x), "
           "never a submodule or a _private name", rule_public_api(repo.imports))


def test_no_import_cycles(repo: Scan) -> None:
    report("Rule 3, import cycles (every edge, function-local too)",
           rule_no_cycles(repo.imports, repo.modules))


def test_physics_and_above_keep_plotting_apart(repo: Scan) -> None:
    report("Rule 4, modules of layers model..baselines other than *.plot import neither "
           "matplotlib nor a *.plot module nor cisopt.benchmark.figures",
           rule_plotting_apart(repo.imports))


def test_physics_imports_nothing_of_learning(repo: Scan) -> None:
    report(f"Rule 5, cisopt.model imports none of {', '.join(PHYSICS_FORBIDDEN)} "
           "(matplotlib allowed in cisopt.model.plot)",
           rule_forbidden(repo.imports, 1, PHYSICS_FORBIDDEN, allow_plot=True))


def test_projectors_know_no_environment(repo: Scan) -> None:
    report(f"Rule 6, cisopt.projection imports none of {', '.join(PROJECTION_FORBIDDEN)}",
           rule_forbidden(repo.imports, 3, PROJECTION_FORBIDDEN))


def test_nothing_imports_the_cli(repo: Scan) -> None:
    report("Rule 7, only cisopt.__main__ imports cisopt.cli", rule_no_cli(repo.imports))


# ----------------------------------------------------------------------------- the checker


FAKE_TREE = {
    "pyproject.toml": '[tool.setuptools.package-dir]\n"cisopt" = "cisopt"\n'
                      '"cisopt.envs" = "envs"\n',
    "cisopt/__init__.py": "",
    "cisopt/errors.py": "class CisoptError(Exception): ...\n",
    "cisopt/cli.py": "from cisopt.model import core\n",
    "cisopt/benchmark/__init__.py": "",
    "cisopt/benchmark/runner.py": "",
    "cisopt/model/__init__.py": "from .core import f\n",
    # function-local upward import of a private name from a plot submodule
    "cisopt/model/core.py": (
        "from typing import TYPE_CHECKING\n"
        "import torch\n"
        "if TYPE_CHECKING:\n"
        "    from cisopt.projection import Projector\n"
        "def f():\n"
        "    from cisopt.region.plot import _plt\n"
        "    return _plt\n"
    ),
    "cisopt/model/plot.py": "import matplotlib.pyplot as plt\n",
    "cisopt/region/__init__.py": "",
    "cisopt/region/plot.py": "import matplotlib\nfrom .. import errors\n",
    # a cycle: a -> b -> a, b's edge inside a method
    "cisopt/projection/__init__.py": "",
    "cisopt/projection/a.py": "from . import b\nimport gymnasium\n",
    "cisopt/projection/b.py": (
        "class B:\n"
        "    def m(self):\n"
        "        from cisopt.projection.a import x\n"
    ),
    "envs/__init__.py": "",
    "envs/env.py": (
        "from cisopt.model.core import f\n"
        "from cisopt.benchmark import runner\n"
        "from cisopt.errors import CisoptError\n"
        "from cisopt.cli import main\n"
    ),
}


@pytest.fixture
def fake(tmp_path: Path) -> Scan:
    for rel, text in FAKE_TREE.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return scan(tmp_path)


def edges(offenders: list[Import]) -> set[tuple[str, str]]:
    return {(i.importer, i.imported) for i in offenders}


def test_checker_maps_and_resolves(fake: Scan) -> None:
    assert set(fake.modules) == {
        "cisopt", "cisopt.errors", "cisopt.cli", "cisopt.benchmark", "cisopt.benchmark.runner",
        "cisopt.model",
        "cisopt.model.core", "cisopt.model.plot", "cisopt.region", "cisopt.region.plot",
        "cisopt.projection", "cisopt.projection.a", "cisopt.projection.b", "cisopt.envs",
        "cisopt.envs.env"}
    found = edges(fake.imports)
    assert ("cisopt.model", "cisopt.model.core") in found  # relative, package __init__
    assert ("cisopt.region.plot", "cisopt.errors") in found  # relative, level 2
    assert ("cisopt.projection.a", "cisopt.projection.b") in found  # from . import module
    assert ("cisopt.envs.env", "cisopt.benchmark.runner") in found  # from package import module
    assert ("cisopt.model.core", "cisopt.projection") in found  # TYPE_CHECKING block
    assert layer_of("cisopt.benchmark.runner") == 7 and layer_of("cisopt.errors") == 0
    assert layer_of("cisopt.envs.env") == 4 and layer_of("cisopt.__main__") == 9


def test_checker_catches_each_rule(fake: Scan) -> None:
    imports = fake.imports
    assert edges(rule_layers(imports)) == {
        ("cisopt.model.core", "cisopt.projection"),
        ("cisopt.model.core", "cisopt.region.plot"),
        ("cisopt.envs.env", "cisopt.benchmark.runner"),
        ("cisopt.envs.env", "cisopt.cli"),
    }
    assert edges(rule_public_api(imports)) == {
        ("cisopt.model.core", "cisopt.region.plot"),  # submodule and private name
        ("cisopt.cli", "cisopt.model.core"),  # from cisopt.model import <submodule>
        ("cisopt.envs.env", "cisopt.model.core"),
        ("cisopt.envs.env", "cisopt.benchmark.runner"),
    }
    cycles = rule_no_cycles(imports, fake.modules)
    assert len(cycles) == 1
    assert cycles[0].startswith("cisopt.projection.a -> cisopt.projection.b -> "
                                "cisopt.projection.a\n")
    assert "cisopt/projection/b.py:3" in cycles[0]
    assert edges(rule_plotting_apart(imports)) == {("cisopt.model.core", "cisopt.region.plot")}
    assert edges(rule_forbidden(imports, 1, PHYSICS_FORBIDDEN, allow_plot=True)) == {
        ("cisopt.model.core", "torch")}
    assert edges(rule_forbidden(imports, 3, PROJECTION_FORBIDDEN)) == {
        ("cisopt.projection.a", "gymnasium")}
    assert edges(rule_no_cli(imports)) == {("cisopt.envs.env", "cisopt.cli")}
    line = str(rule_no_cli(imports)[0])
    assert line == "envs/env.py:4  cisopt.envs.env -> cisopt.cli (main)"


def test_checker_passes_a_clean_tree(tmp_path: Path) -> None:
    tree = {
        "cisopt/__init__.py": "",
        "cisopt/errors.py": "",
        "cisopt/__main__.py": "from cisopt.cli import main\n",
        # `sim` is the function the package binds, not the submodule of that name
        "cisopt/cli.py": "from cisopt.model import f, sim\nfrom cisopt.errors import E\n"
                         "from cisopt.model.plot import draw\n",
        "cisopt/model/__init__.py": "from cisopt.model.core import f\n"
                                    "from cisopt.model.sim import sim\n",
        "cisopt/model/sim.py": "def sim(): ...\n",
        "cisopt/model/core.py": "import casadi\nfrom cisopt.errors import E\n",
        "cisopt/model/plot.py": "import matplotlib\nfrom cisopt.model.core import f\n"
                                "def draw(): ...\n",
    }
    for rel, text in tree.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text, encoding="utf-8")
    s = scan(tmp_path)
    assert len(s.imports) == 10
    assert not rule_layers(s.imports) and not rule_public_api(s.imports)
    assert not rule_no_cycles(s.imports, s.modules) and not rule_plotting_apart(s.imports)
    assert not rule_forbidden(s.imports, 1, PHYSICS_FORBIDDEN, allow_plot=True)
    assert not rule_no_cli(s.imports)


def test_running_a_policy_imports_neither_torch_nor_matplotlib() -> None:
    """The lazy parts of the layer packages stay lazy: a benchmark worker stays light."""
    import subprocess
    import sys

    code = ("import sys\n"
            "import cisopt.benchmark, cisopt.envs, cisopt.baselines, cisopt.projection\n"
            "from cisopt.agents import load_shipped_policy\n"
            "from cisopt.region import StabilityRegion\n"
            "load_shipped_policy('safe-td3-bisection')\n"
            "print(sorted(m for m in ('torch', 'stable_baselines3', 'matplotlib')"
            " if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
    # and a lazy name does resolve (to the submodule's object)
    from cisopt.agents import SafeTD3
    from cisopt.agents.safe_td3 import SafeTD3 as direct

    assert SafeTD3 is direct


# ----------------------------------------------------------------- one home per fact
#: Facts that have one home: (what, a regex of its formula, where it may be written).
#: Any other module that writes the formula out again fails the test.
FACTS = [
    ("logit of tau, log(tau / (1 - tau))",
     r"log\(\s*\w+\s*/\s*\(\s*1(\.0)?\s*-\s*\w+\s*\)\s*\)", ("cisopt/region/region.py",)),
    ("the SOC power bound, (SOC - SOC_min) E eta_d / dt",
     r"eta_d\s*/\s*(\w+\.)?dt\b", ("cisopt/model/limits.py",)),
    ("the SOC update, (eta_c P_ch - P_dis / eta_d) dt / E",
     r"eta_c\s*\*\s*\w+(\[\w+\])?\s*-\s*\w+(\[\w+\])?\s*/\s*(\w+\.)?eta_d",
     ("cisopt/model/limits.py",)),
    ("the observation's vd scaling, (vd - 150) / 50",
     r"-\s*150(\.0)?\s*\)\s*/\s*50|150(\.0)?\s*\+\s*50(\.0)?\s*\*", ()),
    ("the PCC voltage quadratic", r"4(\.0)?\s*\*\s*X\s*\*\s*X|b\s*\*\s*b\s*-\s*4",
     ("cisopt/model/circuit.py",)),
    ("the Thevenin source from a measurement, |vd - Z S / vd|",
     r"abs\(\s*vd\s*-\s*[\w.()]+\s*\*\s*complex\(", ("cisopt/model/circuit.py",)),
    ("box-then-disc clipping into A_op", r"i_max\s*/\s*nrm", ("cisopt/projection/base.py",)),
    ("A_op membership in currents", r"\b(id_)?lo\s*-\s*tol", ("cisopt/projection/base.py",)),
]


def _code_only(source: str) -> str:
    """``source`` with every string literal (docstrings too) and comment blanked out."""
    import io
    import tokenize

    lines = source.splitlines(keepends=True)
    for tok in reversed(list(tokenize.generate_tokens(io.StringIO(source).readline))):
        if tok.type in (tokenize.STRING, tokenize.COMMENT):
            (r0, c0), (r1, c1) = tok.start, tok.end
            if r0 == r1:
                line = lines[r0 - 1]
                lines[r0 - 1] = line[:c0] + " " * (c1 - c0) + line[c1:]
            else:  # a multi-line string: keep the line count
                lines[r0 - 1] = lines[r0 - 1][:c0] + "\n"
                for r in range(r0, r1 - 1):
                    lines[r] = "\n"
                lines[r1 - 1] = " " * c1 + lines[r1 - 1][c1:]
    return "".join(lines)


def _package_sources() -> list[tuple[str, str]]:
    out = []
    for folder in ("cisopt", "envs", "baselines"):
        for dirpath, _, files in os.walk(ROOT / folder):  # symlinked folders not followed
            for f in files:
                if f.endswith(".py"):
                    path = Path(dirpath) / f
                    out.append((path.relative_to(ROOT).as_posix(), _code_only(path.read_text())))
    return out


@pytest.mark.parametrize("what,pattern,owners", FACTS, ids=[f[0] for f in FACTS])
def test_one_home_per_fact(what: str, pattern: str, owners: tuple[str, ...]) -> None:
    import re

    found = [f"{rel}:{text.count(chr(10), 0, m.start()) + 1}"
             for rel, text in _package_sources() for m in re.finditer(pattern, text)]
    stray = [loc for loc in found if not loc.startswith(owners or ("\0",))]
    assert not stray, f"{what} is written out again outside {owners or 'its named constants'}: " \
                      f"{stray}"
    if owners:
        assert found, f"the pattern for {what} no longer finds its home {owners}: update FACTS"


def test_one_home_checker_reads_code_not_prose() -> None:
    import re

    src = ('"""The bound is (SOC - SOC_min) E eta_d / dt."""\n'
           "def f(soc, lim):\n"
           "    # eta_d / dt again, in a comment\n"
           "    return (soc - lim.soc_min) * lim.energy * lim.eta_d / lim.dt\n")
    code = _code_only(src)
    hits = [code.count("\n", 0, m.start()) + 1 for m in re.finditer(FACTS[1][1], code)]
    assert hits == [4]
