"""MkDocs hook: generate the API reference and the CLI reference at build time.

Nothing generated is stored in the repository, so neither page can go stale:

* ``api/<module>.md``, one page per public module of :data:`PUBLIC`: the
  module's docstring, then one mkdocstrings block per name of the module's
  ``__all__`` (read at build time), defined in that package, in the order of
  ``__all__``; names it re-exports from another layer are listed with a link
  to where they are documented. Names are resolved statically (griffe), so
  the lazily imported parts of :mod:`cisopt.region` and :mod:`cisopt.agents`
  are documented without importing torch.
* ``cli.md``: ``cisopt --help`` and the help of every verb (and of each
  ``cisopt bench`` target), from :func:`cisopt.cli.build_parser`, at a fixed
  width of 80 columns.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
from pathlib import Path

import griffe
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.generate")

ROOT = Path(__file__).resolve().parents[2]

#: The public modules, in the order of the layers (README *Layout*), and what each holds.
PUBLIC = {
    "cisopt.model": "layer 1, physics: parameters, presets, the VSC model, stability, impedance, "
                    "GNC, scans, time domain, circuit, limits, uncertainty, certificates",
    "cisopt.region": "layer 2: the learned stability region (DNN1, DNN2), its metrics and "
                     "training, and the certified region",
    "cisopt.projection": "layer 3: projection into the admissible set: the contract, the "
                         "registry, every method, the benchmarks, the C export",
    "cisopt.envs": "layer 4: the frequency-regulation environment, grid scenarios, grid beliefs "
                   "and the safety filter",
    "cisopt.agents": "layer 5: Safe-TD3 and trained policy files",
    "cisopt.baselines": "layer 6: controllers: no ESS, droop, trained agents, the clairvoyant MPC",
    "cisopt.benchmark": "layer 7: `cisopt compare`: controllers, configuration, runner, summary, "
                        "figures",
    "cisopt.validate": "base: the input checks shared by the CLI and the configuration objects",
    "cisopt.parallel": "base: the serial / joblib / Ray backends",
}


def _page_name(module: str) -> str:
    return module.removeprefix("cisopt.")


def _load() -> griffe.Object:
    return griffe.load("cisopt", search_paths=[str(ROOT)], resolve_aliases=False,
                       docstring_parser="google")


def _target(pkg: griffe.Object, module: str, name: str) -> tuple[str, str] | None:
    """``(canonical path, path to document it by)`` of ``module.name``; ``None``: not found.

    The canonical path follows imports to the definition; the path to document it by is
    the public ``module.name`` where griffe sees the name there, else (a lazy name, read
    through the package's PEP 562 ``__getattr__``) the defining submodule's.
    """
    mod = pkg[module.removeprefix("cisopt.")]
    obj = mod.members.get(name)
    if obj is not None and obj.is_module and name in obj.members:
        # ``from .export_c import export_c``: at run time the name is the function, which
        # griffe keeps as a member of the submodule of the same name
        inner = obj.members[name]
        return (inner.target_path if inner.is_alias else inner.path), inner.path
    if obj is not None:
        return (obj.target_path if obj.is_alias else obj.path), f"{module}.{name}"
    for sub in mod.modules.values():
        found = sub.members.get(name)
        if found is not None and not found.is_alias:
            return found.path, found.path
    return None


def api_pages() -> dict[str, str]:
    """``{page path: markdown}`` of the API reference."""
    pkg = _load()
    home: dict[str, str] = {}  # canonical path -> public module documenting it
    anchor: dict[str, str] = {}  # canonical path -> the path it is documented by there
    plan: dict[str, list[tuple[str, str | None]]] = {}
    for module in PUBLIC:
        names = list(importlib.import_module(module).__all__)
        rows = []
        for name in names:
            found = _target(pkg, module, name)
            if found is None:
                log.warning("API reference: %s.%s is in __all__ but was not found", module, name)
                continue
            rows.append((name, *found))
            if found[0].startswith(module + "."):  # defined in this package
                home.setdefault(found[0], module)
                anchor.setdefault(found[0], found[1])
        plan[module] = rows
    pages = {}
    for module, rows in plan.items():
        about = PUBLIC[module]
        lines = [f"# `{module}`", "", f"*{about[0].upper()}{about[1:]}.*", "",
                 f"::: {module}", "    options:", "      members: false",
                 "      show_root_heading: false", "      show_root_toc_entry: false", ""]
        elsewhere = []
        for name, target, by in rows:
            owner = home.get(target)
            if owner == module:
                lines += [f"::: {by}", ""]
            else:
                elsewhere.append((name, target, owner))
        if elsewhere:
            lines += ["## Re-exported", "", f"Also importable from `{module}`:", ""]
            for name, target, owner in elsewhere:
                where = (f"[`{anchor[target]}`]({_page_name(owner)}.md#{anchor[target]})"
                         if owner else f"`{target}`")
                lines.append(f"* `{name}`: {where}")
            lines.append("")
        pages[f"api/{_page_name(module)}.md"] = "\n".join(lines)
    index = ["# API reference", "",
             "The public API is each layer's package (its `__init__.py` and `__all__`): import "
             "from `cisopt.model`, never from a submodule. The layers, lowest first, each "
             "importing only the layers before it:", "",
             "| module | what it holds |", "|---|---|"]
    for module, about in PUBLIC.items():
        index.append(f"| [`{module}`]({_page_name(module)}.md) | {about} |")
    index += ["", "The pages are generated from the docstrings (Google style) at build time "
              "(`docs/hooks/generate.py`)."]
    pages["api/index.md"] = "\n".join(index) + "\n"
    return pages


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse keeps its subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def cli_page() -> str:
    """Markdown of the CLI reference: every verb's ``--help``."""
    from cisopt.cli import build_parser

    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "80"  # argparse reads the width when it formats
    try:
        parser = build_parser()
        lines = ["# Command line", "",
                 "Every verb of `cisopt` and its `--help`, generated from the parser at build "
                 "time (`docs/hooks/generate.py`). `python -m cisopt` is the same command. Bad "
                 "input exits with status 2 and one line naming the field "
                 "(README, *What cisopt refuses*).", "",
                 "```text", parser.format_help().rstrip(), "```", ""]
        for verb, sub in _subparsers(parser).items():
            lines += [f"## `cisopt {verb}`", "", "```text", sub.format_help().rstrip(), "```",
                      ""]
            for what, subsub in _subparsers(sub).items():
                lines += [f"### `cisopt {verb} {what}`", "", "```text",
                          subsub.format_help().rstrip(), "```", ""]
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved
    return "\n".join(lines)


def on_files(files: Files, config) -> Files:
    """Add the generated pages to the site."""
    pages = api_pages()
    pages["cli.md"] = cli_page()
    for path, text in pages.items():
        files.append(File.generated(config, path, content=text))
    return files
