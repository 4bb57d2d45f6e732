"""The command line: label and scan, including bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cisopt.cli import main
from cisopt.model.impedance import admittance_analytic, impedance_analytic
from cisopt.model.labels import label
from cisopt.model.scan import load_scan


def _write(path, text):
    path.write_text(text)
    return path


def test_console_script_help():
    for verb in ("label", "scan"):
        exe = Path(sys.executable).parent / "cisopt"
        out = subprocess.run([str(exe), verb, "--help"], capture_output=True, text=True)
        assert out.returncode == 0 and "usage: cisopt" in out.stdout


def test_label_single_point(capsys):
    assert main(["label", "--vd", "171.5", "--id", "18", "--iq", "-8.7"]) == 0
    assert "UNSTABLE by eigen" in capsys.readouterr().out
    assert main(["label", "--vd", "171.5", "--id", "13.1", "--iq", "-6.3",
                 "--method", "gnc", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["stable"] == 1 and isinstance(res["margin"], float) and res["margin"] > 0


@pytest.mark.parametrize("method", ["eigen", "gnc", "gnc-band"])
def test_label_csv_round_trip(tmp_path, method):
    rng = np.random.default_rng(3)
    ops = np.column_stack([rng.uniform(100, 200, 40), rng.uniform(-20, 20, 40),
                           rng.uniform(-20, 20, 40)])
    lines = ["name,vd,id,iq"] + [f"p{k},{a},{b},{c}" for k, (a, b, c) in enumerate(ops)]
    src = _write(tmp_path / "ops.csv", "\n".join(lines) + "\n")
    out = tmp_path / "out.csv"
    assert main(["label", "--input", str(src), "--output", str(out), "--method", method]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 40 and rows[0]["name"] == "p0"  # nothing dropped, columns kept
    ref = label(ops, method)
    assert [int(r["stable"]) for r in rows] == ref.stable.astype(int).tolist()
    assert np.allclose([float(r["margin"]) for r in rows], ref.margin, rtol=1e-5, atol=1e-9)
    manifest = json.loads((tmp_path / "out.csv.manifest.json").read_text())
    assert manifest["config"]["method"] == method
    assert {"git_revision", "versions", "command", "machine"} <= manifest.keys()
    assert manifest["versions"]["numpy"] == np.__version__


def test_label_param_override_changes_the_answer(capsys):
    args = ["label", "--vd", "171.5", "--id", "18", "--iq", "-8.7", "--json"]
    main(args)
    assert json.loads(capsys.readouterr().out)["stable"] == 0
    main(args + ["--param", "Lg=0.005"])  # a stiffer grid
    assert json.loads(capsys.readouterr().out)["stable"] == 1


@pytest.mark.parametrize(
    "text,needle",
    [
        ("vd,id\n150,1\n", "missing column(s) iq"),
        ("vd,id,iq\n150,1,2\n0,1,2\n", "vd must be a finite number > 0 and <= 1e+06 (V) (line 3"),
        ("vd,id,iq\n150,nan,2\n", "id must be a finite number >= -1e+06 and <= 1e+06 (A) (line 2"),
        ("vd,id,iq\n150,1,abc\n", "iq must be a number (line 2 of bad.csv); got 'abc'"),
        ("vd,id,iq\n", "no operating points"),
    ],
)
def test_label_bad_input_exits_clearly(tmp_path, capsys, text, needle):
    src = _write(tmp_path / "bad.csv", text)
    out = tmp_path / "out.csv"
    assert main(["label", "--input", str(src), "--output", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert not out.exists()  # nothing half-written


def test_label_missing_file_and_unknown_param(tmp_path, capsys):
    assert main(["label", "--input", str(tmp_path / "nope.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["label", "--vd", "150", "--id", "1", "--iq", "1", "--param", "Lgg=1"]) == 2
    assert "did you mean 'Lg'" in capsys.readouterr().err
    assert main(["label", "--vd", "-150", "--id", "1", "--iq", "1"]) == 2
    assert "--vd must be a finite number > 0 and <= 1e+06 (V)" in capsys.readouterr().err


def test_label_nonfinite_single_point(capsys):
    assert main(["label", "--vd", "150", "--id", "nan", "--iq", "1"]) == 2
    assert "--id must be a finite number" in capsys.readouterr().err


def test_scan_small_grid_npz_and_csv(tmp_path):
    out = tmp_path / "scan.npz"
    args = ["scan", "--vd", "150:170:10", "--id", "0:18:9", "--iq=-10:10:10",
            "--fp", "1:5:1", "--output"]
    assert main(args + [str(out)]) == 0
    res = load_scan(out)
    assert res.ops.shape == (27, 3) and res.Z.shape == (27, 5, 2, 2)
    Za = impedance_analytic(res.ops, res.freqs)
    assert np.array_equal(res.Z, Za) and res.manifest["config"]["impedance"] == "analytic"
    out_inj = tmp_path / "scan_inj.npz"
    assert main(args + [str(out_inj), "--impedance", "injection"]) == 0
    # compare admittances: Zdq itself is near-singular where the converter is
    # an almost ideal current source (|Zdq| up to 1e12 Ohm at 1 Hz)
    Yi = -np.linalg.inv(load_scan(out_inj).Z)
    Ya = admittance_analytic(res.ops, res.freqs)
    rel = np.abs(Yi - Ya) / np.linalg.norm(Ya, axis=(-2, -1), keepdims=True)
    assert rel.max() < 1e-6  # round-off of the 12x12 closed-loop solve at 1 Hz
    assert (res.stable_eigen == label(res.ops, "eigen").stable).all()
    assert res.manifest["schema"] == "cisopt.scan/1" and res.manifest["grid"]["fp"] == "1:5:1"
    out_csv = tmp_path / "scan.csv"
    assert main(args + [str(out_csv)]) == 0
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 27 * 5
    assert (tmp_path / "scan.csv.manifest.json").exists()
    z0 = complex(float(rows[0]["Zdd_re"]), float(rows[0]["Zdd_im"]))
    assert abs(z0 - Za[0, 0, 0, 0]) < 1e-6 * abs(Za[0, 0, 0, 0])


def test_scan_bad_axis(tmp_path, capsys):
    assert main(["scan", "--output", str(tmp_path / "x.npz"), "--vd", "200:100:5"]) == 2
    assert "vd needs finite START <= STOP" in capsys.readouterr().err
    assert main(["scan", "--output", str(tmp_path / "x.npz"), "--fp", "1-100"]) == 2
    assert "fp must be START:STOP:STEP" in capsys.readouterr().err


def test_load_scan_errors_name_the_file(tmp_path):
    from cisopt.errors import InputFileError

    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputFileError, match="bad.npz"):
        load_scan(bad)
    with pytest.raises(InputFileError, match="does not exist"):
        load_scan(tmp_path / "missing.npz")


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "cisopt.cli", "--version"],
                         capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("cisopt ")


def test_label_dnn2_with_shipped_model(tmp_path, capsys):
    assert main(["label", "--vd", "171.5", "--id", "18", "--iq", "-8.7", "--method", "dnn2",
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["stable"] == 0 and 0.0 <= res["probability"] < 0.5
    src = _write(tmp_path / "ops.csv", "vd,id,iq\n171.5,13.1,-6.3\n150,0,0\n")
    out = tmp_path / "out.csv"
    assert main(["label", "--input", str(src), "--output", str(out), "--method", "dnn2"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [r["stable"] for r in rows] == ["1", "1"]
    assert main(["label", "--vd", "150", "--id", "0", "--iq", "0", "--method", "dnn2",
                 "--model", str(tmp_path / "none.npz")]) == 2
    assert "none.npz" in capsys.readouterr().err


def test_region_command_prints_and_plots(tmp_path, capsys):
    png, roc = tmp_path / "slices.png", tmp_path / "roc.png"
    assert main(["region", "--plot", str(png), "--roc", str(roc), "--vd", "111.6", "171.5"]) == 0
    out = capsys.readouterr().out
    assert "accuracy" in out and "tau =" in out
    assert png.stat().st_size > 10_000 and roc.stat().st_size > 10_000
    assert main(["region", "--param", "Lg=0.01"]) == 2
    assert "trained for other system parameters" in capsys.readouterr().err


def test_project_single_and_csv(tmp_path, capsys):
    assert main(["project", "--method", "qp", "--vd", "171.5", "--id", "18", "--iq", "-8.7"]) == 0
    assert "projected" in capsys.readouterr().out
    src = _write(tmp_path / "ops.csv", "vd,id,iq\n171.5,18,-8.7\n150,0,0\n111.6,8,-18\n")
    out = tmp_path / "proj.csv"
    assert main(["project", "--method", "bisection", "--input", str(src), "--output",
                 str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:9] == ["vd", "id_raw", "iq_raw", "id", "iq", "status", "distance",
                                 "evals", "time_us"]
    assert [r["status"] for r in rows] == ["projected", "unchanged", "projected"]
    from cisopt.region import load_default_region

    region = load_default_region()
    ops = np.array([[float(r["vd"]), float(r["id"]), float(r["iq"])] for r in rows])
    assert region.is_safe(ops).all()
    assert (tmp_path / "proj.csv.manifest.json").exists()
    # a measured vd outside the operating range: no admissible action, zero power, the reason
    assert main(["project", "--method", "bisection", "--vd", "250", "--id", "1",
                 "--iq", "1"]) == 0
    out = capsys.readouterr().out
    assert "-> (0, 0) A" in out and "infeasible" in out and "outside [100, 200] V" in out
    # a vd that is not a measurement at all is bad input
    assert main(["project", "--method", "bisection", "--vd", "nan", "--id", "1",
                 "--iq", "1"]) == 2
    assert "--vd must be a finite number > 0" in capsys.readouterr().err


def test_bench_projection_small(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "projection", "--n", "40", "--oracle-n", "3", "--output",
                 str(out)]) == 0
    table = capsys.readouterr().out
    assert "| bisection | 40 |" in table and "| oracle | 3 |" in table
    rows = json.loads(out.read_text())
    by = {r["method"]: r for r in rows}
    for m in ("bisection", "nlp", "qp"):
        assert by[m]["in_safe_set"] == 1.0
    assert (tmp_path / "bench.json.manifest.json").exists()


def test_bench_projection_prints_the_yardstick_batch_and_c_rows(tmp_path, capsys):
    from cisopt.projection import find_c_compiler

    out = tmp_path / "bench.json"
    assert main(["bench", "projection", "--n", "60", "--batch", "16", "--methods", "none",
                 "bisection", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| bisection (paper search) | 60 |" in text
    assert "One DNN2 evaluation (numpy, this machine, measured before each row)" in text
    assert "calls of 16 actions" in text
    rows = {r["method"]: r for r in json.loads(out.read_text())}
    assert rows["bisection"]["batch"] == 16
    assert rows["bisection"]["batch_max_diff"] <= 1e-9
    assert rows["bisection"]["batch_status_diff"] == 0
    assert rows["bisection"]["latency_dnn2_evals"] > 0
    if find_c_compiler() is None:
        assert "no C compiler" in text
    else:
        c = rows["bisection (C filter)"]
        assert c["status_diff"] == 0 and c["max_diff"] <= 1e-9 and c["us_per_action"] > 0


def test_export_c_writes_and_builds(tmp_path, capsys):
    import subprocess

    from cisopt.projection import find_c_compiler

    out = tmp_path / "cf"
    assert main(["export-c", "--output", str(out), "--no-compile"]) == 0
    for name in ("cis_filter.h", "cis_filter.c", "cis_dnn2.c", "harness.c", "Makefile",
                 "README.md", "manifest.json"):
        assert (out / name).exists(), name
    assert not (out / "cis_harness").exists()
    if find_c_compiler() is None:
        return
    assert main(["export-c", "--output", str(out)]) == 0
    # one action the paper's Fig. 5 projects: (18, -8.7) A at 171.5 V
    line = subprocess.run([str(out / "cis_harness")], input="3087 -1492.05 171.5\n",
                          capture_output=True, text=True, check=True).stdout.split()
    assert line[2] == "1"  # PROJECTED
    from cisopt.projection import make_projector

    py = make_projector("bisection").project([[3087.0, -1492.05]], 171.5)
    assert np.allclose([float(line[0]), float(line[1])], py.action[0], rtol=0, atol=1e-7)
    # the qp: its SQP in C, the same action to round-off of the Python qp projector
    assert main(["export-c", "--output", str(tmp_path / "qp"), "--method", "qp"]) == 0
    line = subprocess.run([str(tmp_path / "qp" / "cis_harness")], input="3087 -1492.05 171.5\n",
                          capture_output=True, text=True, check=True).stdout.split()
    py = make_projector("qp").project([[3087.0, -1492.05]], 171.5)
    assert line[2] == "1"
    assert np.allclose([float(line[0]), float(line[1])], py.action[0], rtol=0, atol=1e-7)
    capsys.readouterr()
    assert main(["export-c", "--output", str(out), "--method", "nlp"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_train_agent_smoke(tmp_path, capsys):
    out = tmp_path / "agent"
    assert main(["train-agent", "--projector", "bisection", "--steps", "150", "--seed", "1",
                 "--output", str(out)]) == 0
    assert (out / "model.zip").exists() and (out / "manifest.json").exists()
    rows = list(csv.DictReader((out / "training_log.csv").open()))
    assert rows and {"return", "max_abs_df", "mean_abs_df"} <= set(rows[0])


def test_train_agent_recipe_and_its_overrides(tmp_path):
    out = tmp_path / "agent"
    assert main(["train-agent", "--recipe", "fast", "--batch-size", "32", "--projector",
                 "limits", "--steps", "40", "--output", str(out)]) == 0
    cfg = json.loads((out / "manifest.json").read_text())["config"]
    # the fast recipe's widths, update rate and learning rate; the batch given over it
    assert (cfg["hidden"], cfg["train_freq"], cfg["learning_rate"], cfg["batch_size"]) == (
        [256, 256], 2, 3e-4, 32)
    with np.load(out / "policy.npz") as z:
        assert z["W0"].shape == (256, 6)  # the saved actor has the recipe's widths
    out2 = tmp_path / "paper"
    assert main(["train-agent", "--projector", "limits", "--steps", "40", "--learning-rate",
                 "2e-4", "--output", str(out2)]) == 0
    cfg = json.loads((out2 / "manifest.json").read_text())["config"]
    assert (cfg["hidden"], cfg["train_freq"], cfg["learning_rate"], cfg["batch_size"]) == (
        [400, 300], 1, 2e-4, 256)
