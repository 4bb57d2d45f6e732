"""The command line's user experience: progress, -q/-v, --format, JSON numbers, messages, help."""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cisopt.cli import build_parser, main
from cisopt.errors import InvalidParameterError
from cisopt.progress import Progress
from cisopt.validate import plain_text, show

QUICK = ["compare", "--quick", "--controllers", "no-ess", "droop", "--no-figures",
         "--backend", "serial"]


def _run(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    """``python -m cisopt ARGS`` with stderr a pipe (not a terminal)."""
    return subprocess.run([sys.executable, "-m", "cisopt", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1", **env})


def test_piped_compare_shows_progress_lines_and_q_hides_them(tmp_path):
    r = _run([*QUICK, "--output", str(tmp_path / "a")], tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert any(ln.startswith("episodes: ") and "ETA" in ln for ln in lines), r.stderr
    assert any(ln.startswith("episodes: 4/4 (100 %)") for ln in lines), r.stderr
    assert "\r" not in r.stderr  # plain lines, no bar redraws
    assert "no-ess" in r.stdout
    q = _run(["-q", *QUICK, "--output", str(tmp_path / "b")], tmp_path)
    assert q.returncode == 0, q.stderr
    assert q.stderr == ""
    assert q.stdout == r.stdout.replace(str(tmp_path / "a"), str(tmp_path / "b"))
    # -q after the verb too
    q2 = _run([*QUICK, "-q", "--output", str(tmp_path / "c")], tmp_path)
    assert q2.returncode == 0 and q2.stderr == ""


def test_progress_plain_lines_every_interval():
    buf = io.StringIO()
    p = Progress("steps", stream=buf, tty=False, interval=0.0)
    for k in range(1, 4):
        p(k, 3)
    p(3, 3)  # after the end: nothing more
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("steps: 1/3 (33 %)") and "ETA" in lines[0]
    assert lines[-1].startswith("steps: 3/3 (100 %)") and lines[-1].endswith("in all")
    assert len(lines) == 3
    quiet = io.StringIO()
    p = Progress("steps", stream=quiet, tty=False, interval=3600.0)
    for k in range(1, 101):
        p(k, 100)
    assert len(quiet.getvalue().splitlines()) == 2  # the first and the last


def test_progress_on_a_terminal_is_a_tqdm_bar_with_eta():
    buf = io.StringIO()
    p = Progress("steps", stream=buf, tty=True)
    for k in range(1, 6):
        p(k, 5)
    text = buf.getvalue()
    assert "steps" in text and "5/5" in text and "<" in text  # tqdm's elapsed<remaining


@pytest.fixture(scope="module")
def quick_formats(tmp_path_factory):
    """stdout of the quick compare in every format (one run each)."""
    from cisopt.cli import main as cli_main

    out = {}
    base = tmp_path_factory.mktemp("formats")
    for fmt in ("table", "markdown", "csv", "json"):
        buf = io.StringIO()
        old = sys.stdout
        sys.stdout = buf
        try:
            assert cli_main(["-q", *QUICK, "--format", fmt, "--output", str(base / fmt)]) == 0
        finally:
            sys.stdout = old
        out[fmt] = buf.getvalue()
    return out, base


def test_compare_formats_parse_and_markdown_is_markdown_table(quick_formats):
    from cisopt.benchmark.summary import differences_table, markdown_table

    out, base = quick_formats
    doc = json.loads(out["json"])
    names = [s["controller"] for s in doc["summary"]]
    assert names == ["no-ess", "droop"]
    assert isinstance(doc["summary"][0]["max_abs_df_hz"], float)
    assert isinstance(doc["summary"][0]["steps_truly_unstable"], int)
    assert doc["summary"][0]["gap_to_mpc_hz"] is None  # NaN (no mpc run) -> null
    rows = list(csv.DictReader(io.StringIO(out["csv"])))
    assert [r["controller"] for r in rows] == names
    assert float(rows[1]["max_abs_df_hz"]) == pytest.approx(doc["summary"][1]["max_abs_df_hz"])
    saved = json.loads((base / "markdown" / "summary.json").read_text(),
                       parse_constant=lambda c: float(c))
    expected = markdown_table(saved["summary"])
    diffs = differences_table(saved["differences"])
    if diffs:
        expected += ("\n\nDifferences in max |df| (paired by episode; 95 % intervals over "
                     "training seeds and episodes):\n\n" + diffs)
    assert out["markdown"] == expected + "\n"
    table = out["table"]
    assert "\\|" not in table and not any(ln.startswith("|") for ln in table.splitlines())
    assert max(len(line) for line in table.splitlines()) <= 120
    assert "no-ess" in table and "droop" in table


def test_label_json_values_are_numbers(capsys):
    assert main(["label", "--vd", "171.5", "--id", "18", "--iq=-8.7", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("vd", "id", "iq", "margin", "critical_hz"):
        assert isinstance(doc[key], float), key
    assert doc["stable"] == 0 and isinstance(doc["stable"], int)
    assert doc["margin"] == pytest.approx(-0.899146, abs=1e-6)


def test_error_messages_show_plain_values(capsys, monkeypatch):
    assert show(np.float64(-3.0)) == "-3.0"
    assert show((np.float64(1.5), np.int64(2))) == "(1.5, 2)"
    assert show(np.str_("x")) == "'x'"
    assert plain_text("got np.float64(-3.0), np.int64(4), np.True_") == "got -3.0, 4, True"

    def refuse(args: argparse.Namespace) -> int:
        raise InvalidParameterError(f"seconds must be in (0, 60]; got {np.float64(-3.0)!r}")

    monkeypatch.setattr("cisopt.cli._cmd_simulate", refuse)
    parser = build_parser()
    monkeypatch.setattr("cisopt.cli.build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["simulate"].set_defaults(func=refuse)
    assert main(["simulate", "--vd", "171.5", "--id", "18", "--iq=-8.7"]) == 2
    err = capsys.readouterr().err
    assert "np.float64(" not in err and "got -3.0" in err
    assert main(["simulate", "--vd", "171.5", "--id", "18", "--iq=-8.7", "--seconds", "-3"]) == 2
    assert "np.float64(" not in capsys.readouterr().err


def test_python_m_cisopt_works_like_cisopt(tmp_path):
    r = _run(["--help"], tmp_path)
    assert r.returncode == 0 and "usage: cisopt" in r.stdout
    r = _run(["label", "--vd", "171.5", "--id", "18", "--iq=-8.7", "--json"], tmp_path)
    assert r.returncode == 0 and json.loads(r.stdout)["stable"] == 0
    r = _run(["label", "--vd", "-1", "--id", "18", "--iq", "0"], tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("cisopt label: error: --vd must")


def _options(p: argparse.ArgumentParser, path: tuple[str, ...]):
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _options(child, (*path, name))
        elif action.option_strings:
            yield path, action


def test_every_option_of_every_verb_has_help():
    missing = [f"{' '.join(path)} {'/'.join(a.option_strings)}"
               for path, a in _options(build_parser(), ("cisopt",))
               if "-h" not in a.option_strings and not (a.help and a.help.strip())]
    assert not missing, missing


def test_verbosity_options_everywhere():
    parser = build_parser()
    assert parser.parse_args(["-v", "label", "--vd", "1", "--id", "0", "--iq", "0"]).verbosity == 1
    assert parser.parse_args(["label", "-q", "--vd", "1", "--id", "0", "--iq", "0"]).verbosity == -1
    assert parser.parse_args(["bench", "grid", "-q"]).verbosity == -1
    assert parser.parse_args(["label", "--vd", "1", "--id", "0", "--iq", "0"]).verbosity == 0
