"""Run every code snippet of the documentation's guides, in order, as a reader would.

Each page (default: ``docs/extending.md``) runs in its own fresh folder, its
snippets in the order they appear:

* a fenced block with a ``title="PATH"`` (any language) is a file the reader
  writes: it is written to ``PATH`` in the folder;
* a ``python`` block runs in one namespace shared by the page's Python
  blocks, with the folder as the working directory (and first on
  ``sys.path``, as for ``python`` started there);
* a ``bash`` block runs in ``bash -euo pipefail`` in the folder, with this
  interpreter's ``bin`` first on ``PATH``;
* a ``text`` block is output shown to the reader and is not run; any other
  language is refused, so that no snippet goes unchecked.

``pip install`` in a bash block installs into ``<folder>/site`` (``pip`` is a
shell function there that adds ``--target <folder>/site --no-deps``; the folder
is on ``PYTHONPATH`` of every command), never into the environment that runs
this script: a guide's plug-in package stays in the throwaway folder.

Usage: ``python docs/check_snippets.py [PAGE.md ...]``; exit status 1 at the
first snippet that fails, naming the page and line.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import textwrap
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PAGES = [ROOT / "docs" / "extending.md"]
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,})(?P<info>[^`\n]*)\n(?P<body>.*?)\n"
                   r"(?P=indent)(?P=fence)[ \t]*$", re.MULTILINE | re.DOTALL)
TITLE = re.compile(r'title="([^"]+)"')
#: Prepended to every bash snippet: ``pip install`` goes to the throwaway folder.
PIP = """pip() {
  if [ "${1:-}" = install ]; then
    shift; command python -m pip install --target "$SNIPPET_SITE" --no-deps "$@"
  else
    command python -m pip "$@"
  fi
}
"""


def snippets(text: str) -> list[tuple[int, str, str | None, str]]:
    """``(line, language, title, code)`` of every fenced block of ``text``."""
    out = []
    for m in FENCE.finditer(text):
        info = m["info"].strip()
        lang = info.split()[0].lstrip(".").lower() if info else ""
        title = TITLE.search(info)
        body = textwrap.dedent("\n".join(line.removeprefix(m["indent"])
                                         for line in m["body"].split("\n")))
        out.append((text.count("\n", 0, m.start()) + 1, lang, title[1] if title else None,
                    body + "\n"))
    return out


def run_page(page: Path) -> int:
    """Run the snippets of ``page``; return the number run (raises on the first failure)."""
    blocks = snippets(page.read_text(encoding="utf-8"))
    for line, lang, title, _ in blocks:
        if title is None and lang not in ("python", "bash", "text"):
            raise SystemExit(f"{page.name}:{line}: a ```{lang or '(no language)'} block is "
                             "neither a file (title=\"PATH\"), python, bash nor text")
    with tempfile.TemporaryDirectory(prefix="cisopt-snippets-") as tmp:
        work = Path(tmp)
        site = work / "site"
        site.mkdir()
        env = {**os.environ, "SNIPPET_SITE": str(site),
               "PYTHONPATH": os.pathsep.join(p for p in (str(site), str(work),
                                                          os.environ.get("PYTHONPATH")) if p),
               "PATH": os.pathsep.join([str(Path(sys.executable).parent),
                                        os.environ.get("PATH", "")]),
               "MPLBACKEND": "Agg"}
        namespace: dict = {"__name__": "__main__"}
        cwd = os.getcwd()
        sys.path[:0] = [str(work), str(site)]
        os.chdir(work)
        ran = 0
        try:
            for line, lang, title, code in blocks:
                where = f"{page.relative_to(ROOT)}:{line}"
                t0 = time.perf_counter()
                if title is not None:
                    path = work / title
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(code, encoding="utf-8")
                    print(f"--- {where}: wrote {title}", flush=True)
                    continue
                if lang == "text":
                    continue
                print(f"--- {where}: {lang}", flush=True)
                if lang == "python":
                    try:
                        exec(compile(code, where, "exec"), namespace)  # noqa: S102
                    except Exception:
                        traceback.print_exc()
                        raise SystemExit(f"{where}: the python snippet failed") from None
                else:
                    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", PIP + code],
                                          cwd=work, env=env, check=False)
                    if proc.returncode:
                        raise SystemExit(f"{where}: the bash snippet exited with status "
                                         f"{proc.returncode}")
                ran += 1
                print(f"    ({time.perf_counter() - t0:.1f} s)", flush=True)
        finally:
            os.chdir(cwd)
            for p in (str(work), str(site)):
                sys.path.remove(p)
    return ran


def main(argv: list[str] | None = None) -> int:
    """Run the snippets of every page given (default: the guides)."""
    pages = [Path(p).resolve() for p in (argv if argv is not None else sys.argv[1:])]
    t0 = time.perf_counter()
    total = sum(run_page(p) for p in pages or DEFAULT_PAGES)
    print(f"check_snippets: {total} snippets ran in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
