"""``cisopt label --margin/--min-damping`` and ``cisopt scan --margin``: stable with margin.

The references are computed here from the closed-loop matrix with
``np.linalg.eigvals``, not through the label code.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from cisopt.cli import main
from cisopt.errors import InputFileError, InvalidParameterError
from cisopt.model import GridFollowingVSC, StabilityRequirement, VSCParams, label, load_scan

POINT = ["--vd", "171.5", "--id", "13.1", "--iq", "-6.3"]


def _poles(ops) -> np.ndarray:
    return np.linalg.eigvals(GridFollowingVSC(VSCParams()).closed_loop_matrix(np.asarray(ops)))


def _margin(ops) -> np.ndarray:
    return -_poles(ops).real.max(axis=1)


def _damping(ops) -> np.ndarray:
    out = []
    for row in _poles(ops):
        osc = row[np.abs(row.imag) > 1e-9 * np.abs(row)]
        out.append(np.min(-osc.real / np.abs(osc)) if osc.size else 1.0)
    return np.array(out)


def _json(capsys, *args: str) -> dict:
    assert main(["label", *POINT, "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def _refused(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err  # one line
    return err


@pytest.fixture(scope="module")
def point_margin() -> float:
    m = float(_margin([[171.5, 13.1, -6.3]])[0])
    assert 0.0 < m < 1.0  # stable, barely (a lightly damped ~7.5 Hz mode)
    return m


# ---------------------------------------------------------------------------- label
def test_label_margin_single_point(capsys, point_margin):
    plain = _json(capsys)
    assert plain["stable"] == 1 and "requirement" not in plain and "damping" not in plain
    assert plain["margin"] == pytest.approx(point_margin, rel=1e-9)
    zero = _json(capsys, "--margin", "0")
    assert zero["stable"] == 1 and zero["requirement"] == {"sigma": 0.0, "zeta_min": 0.0}
    below = _json(capsys, "--margin", repr(point_margin * (1 - 1e-6)))
    assert below["stable"] == 1
    above = _json(capsys, "--margin", repr(point_margin * (1 + 1e-6)))
    assert above["stable"] == 0  # stable, but not with that margin
    assert above["margin"] == pytest.approx(point_margin, rel=1e-9)  # margin stays -max Re
    assert above["requirement"]["sigma"] == pytest.approx(point_margin * (1 + 1e-6))


def test_label_margin_text_output(capsys, point_margin):
    assert main(["label", *POINT, "--margin", "1"]) == 0
    out = capsys.readouterr().out
    assert "NOT STABLE WITH MARGIN (requirement: max Re(lambda) <= -1 1/s) by eigen" in out
    assert main(["label", *POINT, "--margin", "0.1"]) == 0
    assert "stable with margin (requirement: max Re(lambda) <= -0.1 1/s)" in (
        capsys.readouterr().out)


def test_label_min_damping(capsys):
    zeta = float(_damping([[171.5, 13.1, -6.3]])[0])
    assert 0.0 < zeta < 0.1
    res = _json(capsys, "--min-damping", repr(zeta * (1 - 1e-6)))
    assert res["stable"] == 1 and res["damping"] == pytest.approx(zeta, rel=1e-9)
    assert res["requirement"] == {"sigma": 0.0, "zeta_min": pytest.approx(zeta * (1 - 1e-6))}
    assert _json(capsys, "--min-damping", repr(zeta * (1 + 1e-6)))["stable"] == 0
    # given as 0 it demands nothing but still adds the column
    res = _json(capsys, "--min-damping", "0")
    assert res["stable"] == 1 and res["damping"] == pytest.approx(zeta, rel=1e-9)


def test_label_margin_csv_and_manifest(tmp_path):
    rng = np.random.default_rng(11)
    ops = np.column_stack([rng.uniform(100, 200, 60), rng.uniform(-20, 20, 60),
                           rng.uniform(-20, 20, 60)])
    src = tmp_path / "ops.csv"
    src.write_text("vd,id,iq\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in ops.tolist()))
    out = tmp_path / "out.csv"
    assert main(["label", "--input", str(src), "--output", str(out), "--margin", "2",
                 "--min-damping", "0.02"]) == 0
    rows = list(csv.DictReader(out.open()))
    m, z = _margin(ops), _damping(ops)
    want = ((m >= 2.0) & (z >= 0.02)).astype(int)
    assert [int(r["stable"]) for r in rows] == want.tolist()
    assert 0 < want.sum() < (m > 0).sum()  # the margin removes some stable points
    np.testing.assert_allclose([float(r["margin"]) for r in rows], m, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose([float(r["damping"]) for r in rows], z, rtol=1e-9, atol=1e-12)
    manifest = json.loads((tmp_path / "out.csv.manifest.json").read_text())
    assert manifest["config"]["requirement"] == {"sigma": 2.0, "zeta_min": 0.02}
    # without the flags: plain labels, no damping column, the manifest says so
    assert main(["label", "--input", str(src), "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert "damping" not in rows[0]
    assert [int(r["stable"]) for r in rows] == (m > 0).astype(int).tolist()
    manifest = json.loads((tmp_path / "out.csv.manifest.json").read_text())
    assert manifest["config"]["requirement"] is None


@pytest.mark.parametrize("method", ["gnc", "gnc-band", "dnn2"])
@pytest.mark.parametrize("flags,named", [
    (["--margin", "1"], "--margin"),
    (["--min-damping", "0.05"], "--min-damping"),
    (["--margin", "1", "--min-damping", "0.05"], "--margin and --min-damping"),
])
def test_label_margin_refused_for_methods_without_it(capsys, method, flags, named):
    err = _refused(capsys, ["label", *POINT, "--method", method, *flags])
    assert err.startswith(f"cisopt label: error: {named} must come with")
    assert f"--method {method}" in err and "decay-rate margin" in err


@pytest.mark.parametrize("flag,value,needle", [
    ("--margin", "-1", "--margin must be a finite number >= 0 and < 10000 (1/s); got -1"),
    ("--margin", "nan", "--margin must be a finite number >= 0 and < 10000 (1/s); got nan"),
    ("--margin", "inf", "--margin must be a finite number >= 0 and < 10000 (1/s); got inf"),
    ("--margin", "1e4", "--margin must be a finite number >= 0 and < 10000 (1/s)"),
    ("--margin", "abc", "--margin must be a number"),
    ("--min-damping", "1", "--min-damping must be a finite number >= 0 and < 1; got 1"),
    ("--min-damping", "-0.1", "--min-damping must be a finite number >= 0 and < 1"),
    ("--min-damping", "nan", "--min-damping must be a finite number >= 0 and < 1; got nan"),
])
def test_label_bad_requirement_values(capsys, flag, value, needle):
    err = _refused(capsys, ["label", *POINT, f"{flag}={value}"])
    assert needle in err


def test_label_library_requirement_option():
    pt = [(171.5, 13.1, -6.3)]
    res = label(pt, "eigen", requirement=StabilityRequirement(sigma=1.0))
    assert not res.stable[0] and res.requirement == StabilityRequirement(sigma=1.0)
    assert "damping" not in res.extra
    res = label(pt, "eigen", requirement=StabilityRequirement(zeta_min=0.001))
    assert res.stable[0] and "damping" in res.extra
    assert label(pt, "eigen").requirement is None
    with pytest.raises(InvalidParameterError, match="'gnc' cannot express a stability "
                       "requirement"):
        label(pt, "gnc", requirement=StabilityRequirement(sigma=1.0))
    # a plain requirement (or None) asks nothing a GNC method cannot answer
    assert label(pt, "gnc", requirement=StabilityRequirement()).stable[0]
    assert label(pt, "gnc-band", requirement=None).stable[0]
    with pytest.raises(InvalidParameterError, match="requirement must be a "
                       "StabilityRequirement"):
        label(pt, "eigen", requirement=1.0)


# ----------------------------------------------------------------------------- scan
_TINY = ["--vd", "150:170:10", "--id", "0:18:9", "--iq=-10:10:10", "--fp", "1:3:1"]


def test_scan_margin_sets_the_eigen_labels(tmp_path):
    out = tmp_path / "scan.npz"
    assert main(["scan", "--output", str(out), *_TINY, "--margin", "2.5"]) == 0
    res = load_scan(out)
    m = _margin(res.ops)
    np.testing.assert_allclose(res.margin_eigen, m, rtol=1e-9, atol=1e-9)
    assert np.array_equal(res.stable_eigen, m >= 2.5)
    assert 0 < res.stable_eigen.sum() < (m > 0).sum()  # the margin bites on this grid
    assert res.requirement == StabilityRequirement(sigma=2.5)
    assert res.manifest["requirement"] == {"sigma": 2.5, "zeta_min": 0.0}
    assert res.manifest["config"]["requirement"] == {"sigma": 2.5, "zeta_min": 0.0}
    assert res.stable_gnc is not None
    assert np.array_equal(res.stable_gnc, m > 0)  # the GNC labels stay plain stability
    out_csv = tmp_path / "scan.csv"
    assert main(["scan", "--output", str(out_csv), *_TINY, "--margin", "2.5"]) == 0
    rows = list(csv.DictReader(out_csv.open()))
    assert [int(r["stable_eigen"]) for r in rows[::3]] == (m >= 2.5).astype(int).tolist()
    sidecar = json.loads((tmp_path / "scan.csv.manifest.json").read_text())
    assert sidecar["requirement"] == {"sigma": 2.5, "zeta_min": 0.0}


def test_scan_without_margin_and_old_files_load_plain(tmp_path):
    out = tmp_path / "plain.npz"
    assert main(["scan", "--output", str(out), *_TINY]) == 0
    res = load_scan(out)
    assert res.requirement is None and res.manifest["requirement"] is None
    assert np.array_equal(res.stable_eigen, _margin(res.ops) > 0)
    # a file written before the requirement existed: no "requirement" anywhere
    with np.load(out) as d:
        arrays = {k: d[k] for k in d.files if k != "manifest"}
        meta = json.loads(str(d["manifest"]))
    del meta["requirement"]
    del meta["config"]["requirement"]
    old = tmp_path / "old.npz"
    np.savez(old, manifest=np.array(json.dumps(meta)), **arrays)
    res_old = load_scan(old)
    assert res_old.requirement is None
    assert np.array_equal(res_old.stable_eigen, res.stable_eigen)
    # a corrupt record is refused, naming the file
    meta["requirement"] = {"sigma": -1.0, "zeta_min": 0.0}
    bad = tmp_path / "bad.npz"
    np.savez(bad, manifest=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(InputFileError, match="bad.npz.*requirement"):
        load_scan(bad)


@pytest.mark.parametrize("value", ["-1", "nan", "1e5"])
def test_scan_bad_margin(tmp_path, capsys, value):
    err = _refused(capsys, ["scan", "--output", str(tmp_path / "x.npz"), *_TINY,
                            f"--margin={value}"])
    assert "--margin must be a finite number >= 0 and < 10000 (1/s)" in err
    assert not (tmp_path / "x.npz").exists()
