"""Every bad input refused by name: exit status 2, one line, no traceback, nothing written.

Each case is an argv (or a ``[compare]`` TOML text run through ``cisopt compare
--config``), the exit status it must give (2) and a regex that the single
stderr line must match, naming the field and what was given. Validation must
come before any work: no case writes a file (checked over the whole working
folder), and none runs long (the valid neighbours are stubbed where the work
itself would be slow). Plus positive controls beside the refusals, and the
round trip of ``project``/``label`` output files to the identical float64.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import cisopt.validate
from cisopt.cli import main
from cisopt.errors import InvalidParameterError

# ------------------------------------------------------------------ fixtures
CSV_FILES: dict[str, bytes] = {
    "good": b"vd,id,iq\n150,1,2\n171.5,18,-8.7\n",
    "extra": b"vd,id,iq\n150,1,2\n150,1,2,7\n",
    "fewer": b"vd,id,iq\n150,1,2\n150,1\n",
    "dup": b"vd,id,iq,id\n150,1,2,3\n",
    "emptyname": b"vd,,id,iq\n150,0,1,2\n",
    "nul": b"vd,id,iq\n150,\x00,2\n",
    "binary": b"\x89PNG\r\n\x1a\n\xff\xfe\xfd",
    "underscore": b"vd,id,iq\n1_50,1,2\n",
    "hex": b"vd,id,iq\n150,0x10,2\n",
    "line5": b"vd,id,iq\n150,1,2\n150,1,2\n150,1,2\n-1,1,2\n",
    "empty": b"",
    "blank": b"\n\n  \n",
    "header": b"vd,id,iq\n",
    "nocol": b"vd,id\n150,1\n",
    "nan": b"vd,id,iq\n150,nan,2\n",
    "huge": b"vd,id,iq\n150,1,2\n150,1e308,2\n",
    "word": b"vd,id,iq\n150,1,abc\n",
    "space": b"vd,id,iq\n150,1 0,2\n",
    "quote": b'vd,id,iq\n150,"1,2\n',
}


@dataclass(frozen=True)
class Case:
    """A bad input: its argv (or TOML text), the exit status and the message's regex."""

    argv: tuple[str, ...] | None
    status: int
    pattern: str
    toml: str | None = None


def cli(*argv: str, match: str, case_id: str):
    return pytest.param(Case(tuple(argv), 2, match), id=case_id)


def toml(text: str, *, match: str, case_id: str):
    return pytest.param(Case(None, 2, match, toml=text), id=case_id)


PT = ("--vd", "150", "--id", "1", "--iq", "1")
VD = r"--vd must be a finite number > 0 and <= 1e\+06 \(V\)"
ID = r"--id must be a finite number >= -1e\+06 and <= 1e\+06 \(A\)"
IQ = r"--iq must be a finite number >= -1e\+06 and <= 1e\+06 \(A\)"
TAU = r"--tau must be a finite number > 0 and < 1; got "
NO_FOLDER = r"--output must be a file in an existing folder; got .*does not exist"
A_FOLDER = r"--output must be a file path, not a folder; got .*an existing folder"
A_FILE = r"--output must be a folder; got .*an existing file"
READ_ONLY = r"--output must be a (file|folder) in a writable location; got .*read-only"
NO_MODEL = r"--model must be an existing file; got .*nope\.npz.*does not exist"

LABEL = [
    cli("label", "--vd", "-150", "--id", "1", "--iq", "1", match=VD + "; got -150.0",
        case_id="label-vd-negative"),
    cli("label", "--vd", "0", "--id", "1", "--iq", "1", match=VD + "; got 0.0",
        case_id="label-vd-zero"),
    cli("label", "--vd", "nan", "--id", "1", "--iq", "1", match=VD + "; got nan",
        case_id="label-vd-nan"),
    cli("label", "--vd", "inf", "--id", "1", "--iq", "1", match=VD + "; got inf",
        case_id="label-vd-inf"),
    cli("label", "--vd", "1e308", "--id", "1", "--iq", "1", match=VD + r"; got 1e\+308",
        case_id="label-vd-1e308"),
    cli("label", "--vd", "1_50", "--id", "1", "--iq", "1",
        match=r"--vd must be a number; got '1_50'", case_id="label-vd-underscore"),
    cli("label", "--vd", "150", "--id", "1e308", "--iq", "1", match=ID + r"; got 1e\+308",
        case_id="label-id-1e308"),
    cli("label", "--vd", "150", "--id", "nan", "--iq", "1", match=ID + "; got nan",
        case_id="label-id-nan"),
    cli("label", "--vd", "150", "--id", "1", "--iq=-inf", match=IQ + "; got -inf",
        case_id="label-iq-minus-inf"),
    cli("label", "--vd", "150", "--id", "1", "--iq", "abc",
        match=r"--iq must be a number; got 'abc'", case_id="label-iq-word"),
    cli("label", "--vd", "150", "--id", "1",
        match=r"--input CSV or all of --vd, --id and --iq must be given.*missing --iq",
        case_id="label-point-incomplete"),
    cli("label", "--input", "{csv:good}", "--vd", "150",
        match=r"--input must come alone.*got --input with --vd", case_id="label-input-and-point"),
    cli("label", *PT, "--output", "{tmp}/out.csv",
        match=r"--output must come with --input", case_id="label-output-single-point"),
    cli("label", "--input", "{csv:good}", "--json",
        match=r"--json must come with a single point", case_id="label-json-with-input"),
    cli("label", *PT, "--method", "dnn2", "--tau", "0", match=TAU + "0.0",
        case_id="label-tau-0"),
    cli("label", *PT, "--method", "dnn2", "--tau", "1", match=TAU + "1.0",
        case_id="label-tau-1"),
    cli("label", *PT, "--method", "dnn2", "--tau=-0.5", match=TAU + "-0.5",
        case_id="label-tau-negative"),
    cli("label", *PT, "--method", "dnn2", "--tau", "nan", match=TAU + "nan",
        case_id="label-tau-nan"),
    cli("label", *PT, "--tau", "0.5",
        match=r"--tau must come with a label method that takes a region \(dnn2\); got --method "
        "eigen", case_id="label-tau-without-region"),
    cli("label", *PT, "--method", "dnn2", "--model", "{tmp}/nope.npz", match=NO_MODEL,
        case_id="label-model-missing"),
    cli("label", *PT, "--method", "eigne",
        match=r"argument --method: invalid choice: 'eigne'", case_id="label-method-unknown"),
    cli("label", *PT, "--system", "weak",
        match=r"argument --system: invalid choice: 'weak'", case_id="label-system-unknown"),
    cli("label", *PT, "--bogus", match=r"unrecognized arguments: --bogus",
        case_id="label-unknown-option"),
]

PARAM = [
    cli("label", *PT, "--param", "Lg=1e300",
        match=r"Lg must be a finite number >= 0 and <= 10 \(H\); got 1e\+300",
        case_id="param-Lg-1e300"),
    cli("label", *PT, "--param", "Lg=nan", match=r"Lg must be a finite number >= 0.*; got nan",
        case_id="param-Lg-nan"),
    cli("label", *PT, "--param", "Lg=-1", match=r"Lg must be a finite number >= 0.*; got -1.0",
        case_id="param-Lg-negative"),
    cli("label", *PT, "--param", "Lg=inf", match=r"Lg must be a finite number.*; got inf",
        case_id="param-Lg-inf"),
    cli("label", *PT, "--param", "Lg=1_0", match=r"Lg must be a number; got '1_0'",
        case_id="param-Lg-underscore"),
    cli("label", *PT, "--param", "Lf=0", match=r"Lf must be a finite number > 0 and <= 10",
        case_id="param-Lf-zero"),
    cli("label", *PT, "--param", "f0=1e308",
        match=r"f0 must be a finite number > 0 and <= 1000 \(Hz\); got 1e\+308",
        case_id="param-f0-1e308"),
    cli("label", *PT, "--param", "Vdc=-500", match=r"Vdc must be a finite number > 0",
        case_id="param-Vdc-negative"),
    cli("label", *PT, "--param", "kp_pll=-1", match=r"kp_pll must be a finite number >= 0",
        case_id="param-kp_pll-negative"),
    cli("label", *PT, "--param", "ki_i=1e12", match=r"ki_i must be a finite number .*<= 1e\+09",
        case_id="param-ki_i-huge"),
    cli("label", *PT, "--param", "Cf=2", match=r"Cf must be a finite number > 0 and <= 1 \(F\)",
        case_id="param-Cf-huge"),
    cli("label", *PT, "--param", "delay_samples=1e6",
        match=r"delay_samples must be a finite number >= 0 and <= 100",
        case_id="param-delay-huge"),
    cli("label", *PT, "--param", "pade_order=7", match=r"pade_order must be an integer in \[0, 4\]",
        case_id="param-pade-7"),
    cli("label", *PT, "--param", "pade_order=1.5", match=r"pade_order must be an integer; got",
        case_id="param-pade-float"),
    cli("label", *PT, "--param", "decoupling=maybe",
        match=r"decoupling must be true or false; got 'maybe'", case_id="param-bool-word"),
    cli("label", *PT, "--param", "feedforward=idael", match=r"did you mean 'ideal'",
        case_id="param-choice-typo"),
    cli("label", *PT, "--param", "Lgg=1", match=r"unknown VSC parameter 'Lgg'.*did you mean 'Lg'",
        case_id="param-unknown"),
    cli("label", *PT, "--param", "Lg", match=r"--param expects NAME=VALUE; got 'Lg'",
        case_id="param-no-value"),
]

CSV_CASES = [
    cli("label", "--input", "{tmp}/nope.csv",
        match=r"--input must be an existing file; got .*nope\.csv.*does not exist",
        case_id="csv-missing"),
    cli("label", "--input", "{tmp}/adir", match=r"--input must be an existing file.*a folder",
        case_id="csv-folder"),
    cli("label", "--input", "{csv:extra}",
        match=r"line 3 of extra\.csv must have 3 fields \(vd,id,iq\); got 4",
        case_id="csv-extra-field"),
    cli("label", "--input", "{csv:fewer}", match=r"line 3 of fewer\.csv must have 3 fields",
        case_id="csv-fewer-fields"),
    cli("label", "--input", "{csv:dup}",
        match=r"the header of dup\.csv must name each column once; got 'id' twice",
        case_id="csv-duplicate-column"),
    cli("label", "--input", "{csv:emptyname}",
        match=r"the header of emptyname\.csv must name every column; got an empty name for "
        "column 2", case_id="csv-empty-column-name"),
    cli("label", "--input", "{csv:nul}",
        match=r"nul\.csv must be a UTF-8 text CSV; got binary content \(a NUL byte",
        case_id="csv-nul-byte"),
    cli("label", "--input", "{csv:binary}",
        match=r"binary\.csv must be a UTF-8 text CSV; got binary content \(byte 0x89",
        case_id="csv-binary"),
    cli("label", "--input", "{csv:underscore}",
        match=r"vd must be a number \(line 2 of underscore\.csv\); got '1_50'",
        case_id="csv-underscore"),
    cli("label", "--input", "{csv:hex}",
        match=r"id must be a number \(line 2 of hex\.csv\); got '0x10'", case_id="csv-hex"),
    cli("label", "--input", "{csv:space}",
        match=r"id must be a number \(line 2 of space\.csv\); got '1 0'",
        case_id="csv-space-inside"),
    cli("label", "--input", "{csv:line5}",
        match=r"vd must be a finite number > 0 and <= 1e\+06 \(V\) \(line 5 of line5\.csv\); "
        "got -1.0", case_id="csv-bad-value-line-5"),
    cli("label", "--input", "{csv:empty}",
        match=r"empty\.csv must start with a header line naming the columns vd,id,iq.*empty file",
        case_id="csv-empty-file"),
    cli("label", "--input", "{csv:blank}", match=r"blank\.csv must start with a header line",
        case_id="csv-blank-lines-only"),
    cli("label", "--input", "{csv:header}",
        match=r"header\.csv must have at least one operating point after its header; got none",
        case_id="csv-header-only"),
    cli("label", "--input", "{csv:nocol}",
        match=r"the header of nocol\.csv must have the columns vd,id,iq.*missing column\(s\) iq",
        case_id="csv-missing-column"),
    cli("label", "--input", "{csv:nan}",
        match=r"id must be a finite number .* \(line 2 of nan\.csv\); got nan", case_id="csv-nan"),
    cli("label", "--input", "{csv:huge}",
        match=r"id must be a finite number .* \(line 3 of huge\.csv\); got 1e\+308",
        case_id="csv-1e308"),
    cli("label", "--input", "{csv:word}",
        match=r"iq must be a number \(line 2 of word\.csv\); got 'abc'", case_id="csv-word"),
    cli("label", "--input", "{csv:quote}", match=r"quote\.csv must (be a valid CSV|have)",
        case_id="csv-unterminated-quote"),
    cli("project", "--method", "limits", "--input", "{csv:extra}",
        match=r"line 3 of extra\.csv must have 3 fields", case_id="project-csv-extra-field"),
]

OUTPUTS = [
    cli("label", "--input", "{csv:good}", "--output", "{tmp}/nodir/out.csv", match=NO_FOLDER,
        case_id="label-output-no-folder"),
    cli("label", "--input", "{csv:good}", "--output", "{tmp}/adir", match=A_FOLDER,
        case_id="label-output-folder"),
    cli("label", "--input", "{csv:good}", "--output", "{tmp}/afile/out.csv",
        match=r"--output must be a file in an existing folder; got .*afile.* is a file",
        case_id="label-output-under-a-file"),
    cli("label", "--input", "{csv:good}", "--output", "{tmp}/ro/out.csv", match=READ_ONLY,
        case_id="label-output-read-only"),
    cli("label", "--input", "{csv:good}", "--output", "{tmp}/side.csv",
        match=r"--output must leave room for its manifest 'side\.csv\.manifest\.json'",
        case_id="label-output-manifest-is-a-folder"),
    cli("project", "--method", "limits", "--input", "{csv:good}", "--output",
        "{tmp}/nodir/p.csv", match=NO_FOLDER, case_id="project-output-no-folder"),
    cli("project", "--method", "limits", "--input", "{csv:good}", "--output", "{tmp}/adir",
        match=A_FOLDER, case_id="project-output-folder"),
    cli("project", "--method", "limits", "--input", "{csv:good}", "--output", "{tmp}/ro/p.csv",
        match=READ_ONLY, case_id="project-output-read-only"),
    cli("scan", "--output", "{tmp}/nodir/s.npz", match=NO_FOLDER, case_id="scan-output-no-folder"),
    cli("scan", "--output", "{tmp}/adir", match=A_FOLDER, case_id="scan-output-folder"),
    cli("scan", "--output", "{tmp}/s.txt", match=r"--output must end in \.npz or \.csv; got",
        case_id="scan-output-suffix"),
    cli("scan", "--output", "{tmp}/ro/s.npz", match=READ_ONLY, case_id="scan-output-read-only"),
    cli("train-region", "--output", "{tmp}/nodir/r.npz", match=NO_FOLDER,
        case_id="train-region-output-no-folder"),
    cli("train-region", "--output", "{tmp}/adir", match=A_FOLDER,
        case_id="train-region-output-folder"),
    cli("bench", "projection", "--output", "{tmp}/nodir/b.json", match=NO_FOLDER,
        case_id="bench-output-no-folder"),
    cli("bench", "projection", "--output", "{tmp}/adir", match=A_FOLDER,
        case_id="bench-output-folder"),
    cli("train-agent", "--output", "{tmp}/afile", match=A_FILE,
        case_id="train-agent-output-a-file"),
    cli("train-agent", "--output", "{tmp}/afile/agent",
        match=r"--output must be a folder; got .*afile.* is a file",
        case_id="train-agent-output-under-a-file"),
    cli("train-agent", "--output", "{tmp}/ro/agent", match=READ_ONLY,
        case_id="train-agent-output-read-only"),
    cli("compare", "--output", "{tmp}/afile", match=A_FILE, case_id="compare-output-a-file"),
    cli("compare", "--output", "{tmp}/ro/res", match=READ_ONLY,
        case_id="compare-output-read-only"),
    cli("region", "--plot", "{tmp}/nodir/s.png", match=r"--plot must be a file in an existing "
        "folder", case_id="region-plot-no-folder"),
    cli("region", "--plot", "{tmp}/s.foo", match=r"--plot must end in .*\.png", case_id=
        "region-plot-suffix"),
    cli("region", "--roc", "{tmp}/adir", match=r"--roc must be a file path, not a folder",
        case_id="region-roc-folder"),
    cli("simulate", *PT, "--plot", "{tmp}/nodir/sim.png",
        match=r"--plot must be a file in an existing folder", case_id="simulate-plot-no-folder"),
    cli("simulate", *PT, "--plot", "{tmp}/sim.txt", match=r"--plot must end in",
        case_id="simulate-plot-suffix"),
]

PROJECT = [
    cli("project", "--method", "limits", *PT, "--tau", "0", match=TAU + "0.0",
        case_id="project-tau-0"),
    cli("project", "--method", "limits", *PT, "--tau", "1", match=TAU + "1.0",
        case_id="project-tau-1"),
    cli("project", "--method", "limits", *PT, "--tau=-0.2", match=TAU + "-0.2",
        case_id="project-tau-negative"),
    cli("project", "--method", "limits", *PT, "--tau", "inf", match=TAU + "inf",
        case_id="project-tau-inf"),
    cli("project", "--method", "limits", "--vd", "1e308", "--id", "1", "--iq", "1",
        match=VD + r"; got 1e\+308", case_id="project-vd-1e308"),
    cli("project", "--method", "limits", *PT, "--output", "{tmp}/p.csv",
        match=r"--output must come with --input", case_id="project-output-single-point"),
    cli("project", "--method", "limits", *PT, "--model", "{tmp}/nope.npz", match=NO_MODEL,
        case_id="project-model-missing"),
    cli("project", "--method", "radial", *PT, match=r"argument --method: invalid choice",
        case_id="project-method-unknown"),
    cli("project", *PT, match=r"the following arguments are required: --method",
        case_id="project-method-missing"),
]

SIMULATE = [
    cli("simulate", *PT, "--seconds", "0", match=r"--seconds must be in \(0, 60\]; got 0.0",
        case_id="simulate-seconds-0"),
    cli("simulate", *PT, "--seconds", "nan", match=r"--seconds must be in \(0, 60\]; got nan",
        case_id="simulate-seconds-nan"),
    cli("simulate", *PT, "--seconds", "1e308", match=r"--seconds must be in \(0, 60\]",
        case_id="simulate-seconds-1e308"),
    cli("simulate", *PT, "--seconds", "61", match=r"--seconds must be in \(0, 60\]",
        case_id="simulate-seconds-61"),
    cli("simulate", *PT, "--seconds", "two", match=r"--seconds must be a number; got 'two'",
        case_id="simulate-seconds-word"),
    cli("simulate", *PT, "--kick", "nan", match=r"--kick must be in \[0, 5\] A; got nan",
        case_id="simulate-kick-nan"),
    cli("simulate", *PT, "--kick", "6", match=r"--kick must be in \[0, 5\] A; got 6.0",
        case_id="simulate-kick-6"),
    cli("simulate", *PT, "--angle-kick", "inf", match=r"--angle-kick must be in \[-0.5, 0.5\]",
        case_id="simulate-angle-kick-inf"),
    cli("simulate", *PT, "--kick", "0", "--angle-kick", "0",
        match=r"--kick and --angle-kick are both 0", case_id="simulate-no-kick"),
    cli("simulate", "--vd", "0", "--id", "1", "--iq", "1", match=VD + "; got 0.0",
        case_id="simulate-vd-0"),
    cli("simulate", *PT, "--param", "Lg=1e300", match=r"Lg must be a finite number",
        case_id="simulate-param-Lg-1e300"),
    cli("simulate", "--vd", "150", match=r"the following arguments are required: --id, --iq",
        case_id="simulate-point-missing"),
]

REGION = [
    cli("region", "--vd", "50", match=r"--vd must be a finite number >= 100 and <= 200 \(V\); "
        "got 50.0", case_id="region-vd-50"),
    cli("region", "--vd", "150", "250", match=r"--vd must be .*<= 200 \(V\); got 250.0",
        case_id="region-vd-250"),
    cli("region", "--vd", "nan", match=r"--vd must be a finite number >= 100.*; got nan",
        case_id="region-vd-nan"),
    cli("region", "--vd", "1e308", match=r"--vd must be a finite number.*; got 1e\+308",
        case_id="region-vd-1e308"),
    cli("region", "--projections", match=r"--projections must come with --plot",
        case_id="region-projections-without-plot"),
    cli("region", "--scan", "{csv:good}", match=r"--scan must come with --plot",
        case_id="region-scan-without-plot"),
    cli("region", "--plot", "{tmp}/s.png", "--scan", "{tmp}/nope.npz",
        match=r"--scan must be an existing file", case_id="region-scan-missing"),
    cli("region", "--model", "{tmp}/nope.npz", match=NO_MODEL, case_id="region-model-missing"),
]

SCAN = [
    cli("scan", "--output", "{tmp}/s.npz", "--jobs", "0",
        match=r"--jobs must be a non-zero integer in \[-4096, 4096\] \(-1: all cores\); got 0",
        case_id="scan-jobs-0"),
    cli("scan", "--output", "{tmp}/s.npz", "--jobs", "1e9", match=r"--jobs must be .*; got '1e9'",
        case_id="scan-jobs-float"),
    cli("scan", "--output", "{tmp}/s.npz", "--vd", "0:200:5", match=r"vd must be .*0",
        case_id="scan-vd-0"),
    cli("scan", "--output", "{tmp}/s.npz", "--vd", "100:1e308:1",
        match=r"--vd must be START:STOP:STEP with START > 0 and STOP <= 1e\+06 \(V\); got",
        case_id="scan-vd-1e308"),
    cli("scan", "--output", "{tmp}/s.npz", "--id=-2e6:0:1", match=r"--id must be START:STOP:STEP",
        case_id="scan-id-beyond"),
    cli("scan", "--output", "{tmp}/s.npz", "--fp", "0:10:1",
        match=r"fp must be (> 0 Hz|START:STOP:STEP with START > 0)", case_id="scan-fp-0"),
    cli("scan", "--output", "{tmp}/s.npz", "--vd", "100:200:1e-6",
        match=r"the scan grid .* must have at most 20000000 operating points x frequencies",
        case_id="scan-too-large"),
    cli("scan", "--output", "{tmp}/s.npz", "--vd", "200:100:5", match=r"vd needs finite START",
        case_id="scan-vd-reversed"),
    cli("scan", "--output", "{tmp}/s.npz", "--fp", "1-100", match=r"fp must be START:STOP:STEP",
        case_id="scan-fp-malformed"),
    cli("scan", "--output", "{tmp}/s.npz", "--vd", "nan:200:5", match=r"vd needs finite",
        case_id="scan-vd-nan"),
]

TRAIN_REGION = [
    cli("train-region", "--seed=-1",
        match=r"--seed must be an integer in \[0, 4294967295\]; got -1",
        case_id="train-region-seed-negative"),
    cli("train-region", "--seed", "4294967296", match=r"--seed must be an integer in",
        case_id="train-region-seed-2-32"),
    cli("train-region", "--seed", "1.5", match=r"--seed must be an integer; got '1.5'",
        case_id="train-region-seed-float"),
    cli("train-region", "--config", "{tmp}/nope.toml", match=r"--config must be an existing file",
        case_id="train-region-config-missing"),
]

TRAIN_AGENT = [
    cli("train-agent", "--steps", "0", match=r"--steps must be an integer in \[1, 1000000000\]; "
        "got 0", case_id="train-agent-steps-0"),
    cli("train-agent", "--steps=-5", match=r"--steps must be an integer in \[1, ",
        case_id="train-agent-steps-negative"),
    cli("train-agent", "--recipe", "quick", match=r"--recipe must be one of paper, fast; "
        "got 'quick'", case_id="train-agent-recipe-unknown"),
    cli("train-agent", "--recipe", "fast", "--train-freq", "0",
        match=r"--train-freq must be an integer in \[1, 1000\]; got 0",
        case_id="train-agent-train-freq-0"),
    cli("train-agent", "--batch-size", "100000",
        match=r"--batch-size must be an integer in \[1, 65536\]; got 100000",
        case_id="train-agent-batch-size-too-large"),
    cli("train-agent", "--steps", "1e3", match=r"--steps must be an integer; got '1e3'",
        case_id="train-agent-steps-float"),
    cli("train-agent", "--steps", "1_000", match=r"--steps must be an integer; got '1_000'",
        case_id="train-agent-steps-underscore"),
    cli("train-agent", "--gamma", "2", match=r"--gamma must be a finite number >= 0 and <= 1; "
        "got 2.0", case_id="train-agent-gamma-2"),
    cli("train-agent", "--gamma", "nan", match=r"--gamma must be a finite number.*; got nan",
        case_id="train-agent-gamma-nan"),
    cli("train-agent", "--gamma=-0.1", match=r"--gamma must be .*; got -0.1",
        case_id="train-agent-gamma-negative"),
    cli("train-agent", "--learning-rate", "-1",
        match=r"--learning-rate must be a finite number > 0 and <= 1; got -1.0",
        case_id="train-agent-lr-negative"),
    cli("train-agent", "--learning-rate", "0", match=r"--learning-rate must be .*> 0",
        case_id="train-agent-lr-0"),
    cli("train-agent", "--learning-rate", "inf", match=r"--learning-rate must be .*; got inf",
        case_id="train-agent-lr-inf"),
    cli("train-agent", "--noise", "nan",
        match=r"--noise must be a finite number >= 0.05 and <= 10; got nan",
        case_id="train-agent-noise-nan"),
    cli("train-agent", "--noise", "1e308", match=r"--noise must be .*; got 1e\+308",
        case_id="train-agent-noise-1e308"),
    cli("train-agent", "--noise", "0.01", match=r"--noise must be a finite number >= 0.05",
        case_id="train-agent-noise-below-min"),
    cli("train-agent", "--region-penalty=-1",
        match=r"--region-penalty must be a finite number >= 0", case_id="train-agent-penalty-neg"),
    cli("train-agent", "--region-penalty", "nan", match=r"--region-penalty must be .*; got nan",
        case_id="train-agent-penalty-nan"),
    cli("train-agent", "--seed=-1", match=r"--seed must be an integer in \[0, 4294967295\]",
        case_id="train-agent-seed-negative"),
    cli("train-agent", "--model", "{tmp}/nope.npz", match=NO_MODEL,
        case_id="train-agent-model-missing"),
    cli("train-agent", "--projector", "bisect", match=r"argument --projector: invalid choice",
        case_id="train-agent-projector-unknown"),
]

COMPARE = [
    cli("compare", "--jobs", "0", match=r"--jobs must be a non-zero integer", case_id=
        "compare-jobs-0"),
    cli("compare", "--jobs", "many", match=r"--jobs must be an integer; got 'many'",
        case_id="compare-jobs-word"),
    cli("compare", "--episodes", "0", match=r"--episodes must be an integer in \[1, 10000\]; "
        "got 0", case_id="compare-episodes-0"),
    cli("compare", "--episodes", "10001", match=r"--episodes must be an integer in \[1, 10000\]",
        case_id="compare-episodes-huge"),
    cli("compare", "--episodes", "2.5", match=r"--episodes must be an integer; got '2.5'",
        case_id="compare-episodes-float"),
    cli("compare", "--seed=-1", match=r"--seed must be an integer in \[0, 4294957295\]; got -1",
        case_id="compare-seed-negative"),
    cli("compare", "--config", "{tmp}/nope.toml", match=r"--config must be an existing file",
        case_id="compare-config-missing"),
    cli("compare", "--model", "{tmp}/nope.npz", match=NO_MODEL, case_id="compare-model-missing"),
    cli("compare", "--controllers", "dropo", match=r"argument --controllers: invalid choice",
        case_id="compare-controller-unknown"),
    cli("compare", "--backend", "dask", match=r"argument --backend: invalid choice",
        case_id="compare-backend-unknown"),
]

BENCH = [
    cli("bench", "projection", "--n", "0", match=r"--n must be an integer in \[1, 10000000\]; "
        "got 0", case_id="bench-n-0"),
    cli("bench", "projection", "--n=-3", match=r"--n must be an integer in \[1, ",
        case_id="bench-n-negative"),
    cli("bench", "projection", "--n", "1e3", match=r"--n must be an integer; got '1e3'",
        case_id="bench-n-float"),
    cli("bench", "projection", "--oracle-n=-1", match=r"--oracle-n must be an integer in \[1, ",
        case_id="bench-oracle-n-negative"),
    cli("bench", "projection", "--oracle-n", "0", match=r"--oracle-n must be an integer in",
        case_id="bench-oracle-n-0"),
    cli("bench", "projection", "--seed=-1", match=r"--seed must be an integer in \[0, ",
        case_id="bench-seed-negative"),
    cli("bench", "projection", "--model", "{tmp}/nope.npz", match=NO_MODEL,
        case_id="bench-model-missing"),
    cli("bench", match=r"the following arguments are required: WHAT", case_id="bench-no-what"),
]

C = "[compare]\n"
TOML = [
    toml(C + "seed = true", match=r"seed must be an integer in \[0, 4294957295\]; got True "
         r"\(\[compare\] in c\.toml\)", case_id="toml-seed-bool"),
    toml(C + "seed = -1", match=r"seed must be an integer .*; got -1", case_id="toml-seed-neg"),
    toml(C + 'figures = "no"', match=r"figures must be true or false; got 'no'",
         case_id="toml-figures-string"),
    toml(C + 'droop_gain = "big"', match=r"droop_gain must be a finite number >= 0 and <= "
         r"1e\+09 \(W/Hz\); got 'big'", case_id="toml-droop-gain-string"),
    toml(C + "droop_gain = 1e308", match=r"droop_gain must be .*; got 1e\+308",
         case_id="toml-droop-gain-1e308"),
    toml(C + "droop_gain = nan", match=r"droop_gain must be .*; got nan",
         case_id="toml-droop-gain-nan"),
    toml(C + "region = 5", match=r"region must be a region model file path; got 5",
         case_id="toml-region-int"),
    toml(C + 'region = "nope.npz"', match=r"region must be an existing file; got 'nope\.npz'",
         case_id="toml-region-missing"),
    toml(C + 'agents = "foo"', match=r"agents must be a table of agent name = policy file; "
         "got 'foo'", case_id="toml-agents-string"),
    toml(C + "address = 12", match=r"address must be a Ray cluster address \(a string\); got 12",
         case_id="toml-address-int"),
    toml(C + 'controllers = "droop"', match=r"controllers must be a list of controller names; "
         "got 'droop'", case_id="toml-controllers-string"),
    toml(C + "controllers = []", match=r"controllers must name at least one controller",
         case_id="toml-controllers-empty"),
    toml(C + 'controllers = ["dropo"]', match=r"controllers must be one of .*did you mean "
         "'droop'", case_id="toml-controllers-typo"),
    toml(C + "controllers = [1]", match=r"controllers must be one of .*; got 1",
         case_id="toml-controllers-int"),
    toml("[compare.agents]\nsafe-td3-bisection = 'nope.npz'",
         match=r"agents\.safe-td3-bisection must be an existing file \(or a folder of "
         r"seed-<k>/policy\.npz\); got 'nope\.npz' \(does not exist\)",
         case_id="toml-agent-file-missing"),
    toml("[compare.agents]\nsafe-td3-bisection = 3",
         match=r"agents\.safe-td3-bisection must be a policy file path; got 3",
         case_id="toml-agent-file-int"),
    toml("[compare.agents]\nsafe-td3-foo = 'x.npz'", match=r"agents must map a known agent .*"
         "got unknown agent 'safe-td3-foo'", case_id="toml-agent-unknown"),
    toml("episodes = 3\n[compare]\n", match=r"episodes must be inside the \[compare\] table "
         r"\(in c\.toml\); got a top-level key next to \[compare\]",
         case_id="toml-top-level-next-to-compare"),
    toml("[other]\nx = 1\n[compare]\nepisodes = 3", match=r"other must be inside the \[compare\]",
         case_id="toml-other-table-next-to-compare"),
    toml("compare = 5", match=r"compare must be a table of CompareConfig fields",
         case_id="toml-compare-not-a-table"),
    toml(C + "episode = 3", match=r"episode must be a CompareConfig field.*got unknown key "
         "'episode' \\(did you mean 'episodes'\\?\\)", case_id="toml-unknown-key"),
    toml(C + "episodes = 2.0", match=r"episodes must be an integer in \[1, 10000\]; got 2.0",
         case_id="toml-episodes-float"),
    toml(C + "episodes = 0", match=r"episodes must be an integer in \[1, 10000\]; got 0",
         case_id="toml-episodes-0"),
    toml(C + "episode_steps = true", match=r"episode_steps must be an integer .*; got True",
         case_id="toml-episode-steps-bool"),
    toml(C + "mpc_max_iter = 1e9", match=r"mpc_max_iter must be an integer in \[1, 1000000\]",
         case_id="toml-mpc-max-iter-float"),
    toml(C + "n_jobs = 0", match=r"n_jobs must be a non-zero integer", case_id="toml-n-jobs-0"),
    toml(C + "n_jobs = true", match=r"n_jobs must be a non-zero integer.*; got True",
         case_id="toml-n-jobs-bool"),
    toml(C + "backend = 1", match=r"backend must be one of serial, joblib, ray; got 1",
         case_id="toml-backend-int"),
    toml(C + 'backend = "dask"', match=r"backend must be one of serial, joblib, ray; got 'dask'",
         case_id="toml-backend-unknown"),
    toml(C + "system = 3", match=r"system must be one of paper, .*; got 3",
         case_id="toml-system-int"),
    toml(C + "episodes = ", match=r"c\.toml must be valid TOML; got", case_id="toml-invalid"),
]

CASES = (LABEL + PARAM + CSV_CASES + OUTPUTS + PROJECT + SIMULATE + REGION + SCAN
         + TRAIN_REGION + TRAIN_AGENT + COMPARE + BENCH + TOML)


def _snapshot(root: Path) -> dict[str, float]:
    return {str(p.relative_to(root)): p.stat().st_mtime for p in root.rglob("*")}


@pytest.fixture()
def workdir(tmp_path, monkeypatch):
    """A working folder with the case files, a read-only folder and cwd set to it."""
    for name, data in CSV_FILES.items():
        (tmp_path / f"{name}.csv").write_bytes(data)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("a file\n")
    (tmp_path / "side.csv.manifest.json").mkdir()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if hasattr(os, "geteuid") and os.geteuid() == 0:  # root writes anywhere: emulate it
        real = os.access

        def access(path, mode, *args, **kwargs):
            if mode & os.W_OK and Path(path).resolve().is_relative_to(ro.resolve()):
                return False
            return real(path, mode, *args, **kwargs)

        monkeypatch.setattr(cisopt.validate.os, "access", access)
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    ro.chmod(0o755)


def _argv(case: Case, tmp: Path) -> list[str]:
    if case.toml is not None:
        (tmp / "c.toml").write_text(case.toml)
        return ["compare", "--config", str(tmp / "c.toml"), "--output", str(tmp / "res")]
    out = []
    for a in case.argv:
        a = re.sub(r"\{csv:(\w+)\}", lambda m: str(tmp / f"{m.group(1)}.csv"), a)
        out.append(a.replace("{tmp}", str(tmp)))
    return out


def test_the_suite_is_large_enough():
    assert len(CASES) >= 100
    verbs = {c.values[0].argv[0] if c.values[0].argv else "compare" for c in CASES}
    assert verbs == {"label", "project", "simulate", "region", "scan", "train-region",
                     "train-agent", "compare", "bench"}


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_refused_by_name(case, workdir, capsys):
    argv = _argv(case, workdir)
    before = _snapshot(workdir)
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == case.status, cap.err
    assert "Traceback" not in cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err  # one line
    assert re.match(r"cisopt( [a-z-]+( projection)?)?: error: \S", lines[0]), lines[0]
    assert re.search(case.pattern, lines[0]), lines[0]
    assert cap.out == ""
    assert _snapshot(workdir) == before  # nothing written, not even partly


# ---------------------------------------------------------- AgentConfig (Python API)
@pytest.mark.parametrize("field, value, match", [
    ("steps", 0, r"steps must be an integer in \[1, 1000000000\]; got 0"),
    ("steps", 2.0, r"steps must be an integer .*; got 2.0"),
    ("seed", True, r"seed must be an integer .*; got True"),
    ("gamma", 1.5, r"gamma must be a finite number >= 0 and <= 1; got 1.5"),
    ("learning_rate", float("nan"), r"learning_rate must be a finite number > 0 .*; got nan"),
    ("tau", 0.0, r"tau must be a finite number > 0 and <= 1; got 0.0"),
    ("per_alpha", 2.0, r"per_alpha must be a finite number >= 0 and <= 1"),
    ("noise_sigma_min", -1.0, r"noise_sigma_min must be a finite number >= 0"),
    ("noise_sigma0", float("inf"), r"noise_sigma0 must be a finite number .*; got inf"),
    ("hidden", (), r"hidden must be a list of 1 to 16 layer widths; got \(\)"),
    ("hidden", (400, 0), r"hidden must be an integer in \[1, 65536\]; got 0"),
    ("learning_starts", -1, r"learning_starts must be an integer in \[0, "),
    ("p_only", "no", r"p_only must be true or false; got 'no'"),
    ("region_penalty", 1e308, r"region_penalty must be a finite number >= 0 .*1e\+308"),
    ("projector", "bisect", r"projector must be one of .*; got 'bisect'"),
    ("system", 5, r"system must be one of paper, .*; got 5"),
    ("region", 5, r"region must be a region model file path; got 5"),
    ("batch_size", 0, r"batch_size must be an integer in \[1, 65536\]; got 0"),
    ("train_freq", 1.5, r"train_freq must be an integer in \[1, 1000\]; got 1.5"),
])
def test_agent_config_refuses_by_field(field, value, match):
    from cisopt.agents import AgentConfig

    with pytest.raises(InvalidParameterError, match=match):
        AgentConfig(**{field: value})


# ------------------------------------------------------------- projector options (Python API)
@pytest.mark.parametrize("field, value, match", [
    ("mu_init", 0.0, r"mu_init must be a finite number > 0 and <= 1000; got 0.0"),
    ("cold_mu_init", float("nan"), r"cold_mu_init must be a finite number > 0 .*; got nan"),
    ("tol", -1e-8, r"tol must be a finite number > 0 and <= 1; got -1e-08"),
    ("delta", 2.0, r"delta must be a finite number >= 0 and <= 1; got 2.0"),
    ("max_iter", 3.0, r"max_iter must be an integer in \[0, 100000\]; got 3.0"),
])
def test_nlp_options_refused_by_field(field, value, match):
    from cisopt.projection import make_projector

    with pytest.raises(InvalidParameterError, match=match):
        make_projector("nlp", **{field: value})


# ------------------------------------------------------------- positive controls
class _Reached(Exception):
    """Raised by a stub in place of the real work: every check before it passed."""


def test_good_neighbours_pass_the_checks(workdir, capsys, monkeypatch):
    import cisopt.agents
    import cisopt.benchmark

    seen = {}

    def stub_train(cfg, output, **kw):
        seen["agent"] = cfg
        raise _Reached

    def stub_compare(cfg, **kw):
        seen["compare"] = cfg
        raise _Reached

    monkeypatch.setattr(cisopt.agents, "train_agent", stub_train)
    monkeypatch.setattr(cisopt.benchmark, "compare", stub_compare)
    with pytest.raises(_Reached):
        main(["train-agent", "--steps", "1", "--gamma", "1", "--learning-rate", "1",
              "--noise", "0.05", "--region-penalty", "0", "--seed", "4294967295",
              "--output", str(workdir / "new" / "agent")])
    cfg = seen["agent"]
    assert (cfg.steps, cfg.gamma, cfg.noise_sigma0, cfg.seed) == (1, 1.0, 0.05, 2**32 - 1)
    with pytest.raises(_Reached):
        main(["compare", "--jobs", "-1", "--episodes", "10000", "--seed", "0",
              "--output", str(workdir / "adir")])
    assert seen["compare"].episodes == 10000 and seen["compare"].n_jobs == -1
    assert not (workdir / "new").exists()  # a folder output is created by the work only


def test_good_toml_next_to_the_bad_ones(workdir):
    from cisopt.agents import shipped_agents
    from cisopt.benchmark import CompareConfig, policy_path

    assert "safe-td3-bisection" in shipped_agents()
    policy = policy_path("safe-td3-bisection", {})
    p = workdir / "c.toml"
    p.write_text(
        '[compare]\ncontrollers = ["no-ess", "Droop"]\nepisodes = 2\nseed = 5\n'
        'episode_steps = 3\nbackend = "serial"\nn_jobs = 1\ndroop_gain = 5000\n'
        'mpc_max_iter = 10\nfigures = false\nsystem = "paper"\naddress = "auto"\n'
        f"[compare.agents]\nsafe-td3-bisection = '{policy}'\n")
    cfg = CompareConfig.from_toml(p)
    assert cfg.controllers == ("no-ess", "droop") and cfg.droop_gain == 5000.0
    assert cfg.agents == {"safe-td3-bisection": str(policy)} and cfg.figures is False
    p.write_text("episodes = 3\nseed = 7\n")  # no [compare] table: the top level
    assert CompareConfig.from_toml(p).episodes == 3


def test_good_points_params_and_csv_oddities_that_are_fine(workdir, capsys):
    # the edges of each accepted range
    assert main(["label", "--vd", "1e6", "--id=-1e6", "--iq", "0", "--param", "Lg=10",
                 "--param", "Lf=1e-3", "--param", "decoupling=off", "--json"]) == 0
    assert main(["project", "--method", "limits", "--vd", "150", "--id", "25", "--iq", "0",
                 "--tau", "0.999"]) == 0
    capsys.readouterr()
    # a UTF-8 BOM, CRLF line ends, quoted fields, spaces around values, blank lines, extra
    # columns and an exponent are all fine
    src = workdir / "ok.csv"
    src.write_bytes(b'\xef\xbb\xbfname, vd ,id,iq\r\n"a, b", 150 ,1.5e1,-2\r\n\r\nc,171.5,0,+0\r\n')
    out = workdir / "ok_out.csv"
    assert main(["label", "--input", str(src), "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [r["name"] for r in rows] == ["a, b", "c"] and rows[0]["stable"] in ("0", "1")
    assert main(["region", "--vd", "100", "200"]) == 0
    assert "accuracy" in capsys.readouterr().out


def test_simulate_says_why_there_is_no_growth_rate(capsys):
    assert main(["simulate", "--vd", "150", "--id", "1", "--iq", "1", "--seconds", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out and "no growth rate fitted over 0.1 s (the run is too short" in out


# -------------------------------------------------------------------- round trips
def _write_ops(path: Path, ops: np.ndarray) -> None:
    lines = [",".join(repr(float(x)) for x in op) for op in ops]
    path.write_text("vd,id,iq\n" + "\n".join(lines) + "\n")


@pytest.mark.parametrize("method", ["bisection", "qp"])
def test_project_output_reads_back_as_the_identical_float64(tmp_path, method):
    from cisopt.projection import make_projector
    from cisopt.region import load_default_region

    rng = np.random.default_rng(7)
    ops = np.column_stack([rng.uniform(110, 190, 12), rng.uniform(-20, 20, 12),
                           rng.uniform(-20, 20, 12)])
    ops[0] = (171.5, 18.0, -8.7)
    src = tmp_path / "ops.csv"
    _write_ops(src, ops)
    out = tmp_path / "out.csv"
    assert main(["project", "--method", method, "--input", str(src), "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    got = np.array([[float(r[k]) for k in ("vd", "id_raw", "iq_raw", "id", "iq", "distance")]
                    for r in rows])
    proj = make_projector(method, region=load_default_region())
    want = []
    for k in range(len(ops)):
        r = proj.project_currents(ops[k : k + 1])
        want.append([*ops[k], r.op[0, 1], r.op[0, 2], r.distance[0]])
    assert np.array_equal(got, np.array(want))  # exact, not approximately
    assert any(r["status"] == "projected" for r in rows)


@pytest.mark.parametrize("method", ["eigen", "dnn2"])
def test_label_output_reads_back_as_the_identical_float64(tmp_path, method):
    from cisopt.model import label
    from cisopt.region import load_default_region

    src = tmp_path / "ops.csv"
    ops = np.array([[171.5, 18.0, -8.7], [151.5, 13.1, -6.3], [123.456789, 1 / 3, -2 / 7]])
    _write_ops(src, ops)
    out = tmp_path / "out.csv"
    assert main(["label", "--method", method, "--input", str(src), "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    options = {"region": load_default_region()} if method == "dnn2" else {}
    ref = label(ops, method, **options).columns()
    new = [k for k in ref if k not in ("vd", "id", "iq", "stable")]
    assert new  # margin and the method's own columns
    for k in new:
        if np.asarray(ref[k]).dtype.kind == "f":
            assert [float(r[k]) for r in rows] == np.asarray(ref[k]).tolist(), k


@pytest.mark.parametrize("toml,field", [
    ("seed = true\n", "seed"), ('seed = "x"\n', "seed"), ("n_uniform = 2.5\n", "n_uniform"),
    ('falsify = "no"\n', "falsify"), ("band_margin = -1.0\n", "band_margin"),
    ("vd_range = [100.0]\n", "vd_range"), ('vd_range = ["a", 200]\n', "vd_range"),
    ('scan_axes = "fp"\n', "scan_axes"), ('[dnn2]\nepochs = "x"\n', "dnn2.epochs"),
    ("[dnn2]\nlr = -1.0\n", "dnn2.lr"), ("[dnn1]\nhidden = [64, 0]\n", "dnn1.hidden"),
    ("dnn2 = 3\n", "dnn2"),
])
def test_train_region_config_types_refused_before_training(toml, field, tmp_path, capsys):
    from cisopt.cli import main

    cfg = tmp_path / "region.toml"
    cfg.write_text(toml)
    out = tmp_path / "region.npz"
    assert main(["train-region", "--config", str(cfg), "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
    assert not out.exists()
