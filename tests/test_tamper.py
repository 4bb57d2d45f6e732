"""File tampering: every edit of a region or policy file is refused, or documented as trusted.

A model file's SHA-256 covers its whole content (every array with name,
dtype and shape, every header field; :func:`cisopt.manifest.content_sha256`),
so an edit that keeps the recorded hash is refused as "does not match its
recorded SHA-256". An attacker can also *recompute* the hash: the file is
then self-consistent, and what protects the user is

* the value checks of the loader (float dtype, finite weights, ``in_std > 0``,
  ``tau`` in (0, 1), consistent shapes and dimensions, known activation,
  well-formed domain, no missing or extra array or header field), and the
  header's agreement with the hashed training record (a region's ``tau`` not
  below its calibrated ``tau``, its domain within its training box); and,
  for a file that passes all of them,
* provenance: cisopt cannot tell a self-consistent forgery from a retrained
  model (anyone can train one), so it trusts it, and records the hash it
  computed from the loaded content - which differs from the shipped file's -
  wherever the model is recorded (``region.sha256``, ``policy.sha256``, the
  ``agents`` of ``cisopt compare``'s manifest).

Every refusal raises :class:`RegionFileError` / :class:`PolicyFileError`
(both :class:`~cisopt.errors.InputFileError`) with the file's path and the
reason in one line.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cisopt.agents import agents_dir, load_policy, seed_policies
from cisopt.agents.policy import PolicyFileError
from cisopt.errors import InputFileError
from cisopt.manifest import content_sha256
from cisopt.model import eigen_stability
from cisopt.region import RegionFileError, StabilityRegion, default_region_path

SHIPPED_POLICY = seed_policies(agents_dir() / "safe-td3-bisection")[0][1]
KINDS = {
    # kind: (shipped file, header key, loader, error class, float dtype, a weight, its integer view)
    "region": (default_region_path(), "meta", StabilityRegion.load, RegionFileError,
               np.float64, "W1", np.int64),
    "policy": (SHIPPED_POLICY, "header", load_policy, PolicyFileError,
               np.float32, "W1", np.int32),
}


# --------------------------------------------------------------------- helpers
def _copy(kind: str, tmp_path: Path) -> Path:
    dst = tmp_path / f"{kind}.npz"
    shutil.copyfile(KINDS[kind][0], dst)
    return dst


def _read(path: Path, key: str) -> tuple[dict, dict]:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(str(arrays.pop(key))), arrays


def _write(path: Path, key: str, header: dict, arrays: dict, *, rehash: bool) -> Path:
    """Write a tampered file; ``rehash`` recomputes the SHA-256 as an attacker can."""
    header = dict(header)
    if rehash:
        header.pop("sha256", None)
        header["sha256"] = content_sha256(header, arrays)
    np.savez(path, **{key: np.array(json.dumps(header))}, **arrays)
    return path


def _tamper(kind: str, tmp_path: Path, edit, *, rehash: bool) -> Path:
    """Copy the shipped file of ``kind``, apply ``edit(header, arrays)``, write it back."""
    key = KINDS[kind][1]
    header, arrays = _read(KINDS[kind][0], key)
    edit(header, arrays)
    return _write(tmp_path / f"tampered-{kind}.npz", key, header, arrays, rehash=rehash)


def _refused(kind: str, path: Path, match: str) -> str:
    """Load ``path``; it must raise the kind's error, one line, naming the file."""
    _, _, load, error, *_ = KINDS[kind]
    with pytest.raises(error, match=match) as info:
        load(path)
    msg = str(info.value)
    assert isinstance(info.value, InputFileError)
    assert str(path) in msg and "\n" not in msg, msg
    return msg


def _shipped_sha(kind: str) -> str:
    return KINDS[kind][2](KINDS[kind][0]).sha256


# ------------------------------------------------------- byte-level damage
@pytest.mark.parametrize("kind", KINDS)
def test_truncated(kind, tmp_path):
    p = _copy(kind, tmp_path)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    _refused(kind, p, "corrupted")


@pytest.mark.parametrize("kind", KINDS)
def test_one_byte_flipped_in_the_middle(kind, tmp_path):
    p = _copy(kind, tmp_path)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    _refused(kind, p, "corrupted")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("content", [b"", bytes(np.random.default_rng(0).integers(0, 256, 4096,
                                                                                   np.uint8)),
                                     b"PK\x03\x04garbage", b"\x93NUMPY garbage"],
                         ids=["empty", "random-bytes", "zip-magic", "npy-magic"])
def test_not_a_model_file(kind, content, tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(content)
    _refused(kind, p, "corrupted or not a cisopt")


@pytest.mark.parametrize("kind", KINDS)
def test_a_directory_and_a_missing_file(kind, tmp_path):
    d = tmp_path / "folder.npz"
    d.mkdir()
    _refused(kind, d, "is a directory")
    msg = _refused(kind, tmp_path / "missing.npz", "does not exist")
    if kind == "policy":  # also a FileNotFoundError, as callers of load_policy expect
        with pytest.raises(FileNotFoundError):
            load_policy(tmp_path / "missing.npz")
    assert "missing.npz" in msg


@pytest.mark.parametrize("kind", KINDS)
def test_a_single_npy_array(kind, tmp_path):
    p = tmp_path / "single.npz"
    with p.open("wb") as fh:
        np.save(fh, np.zeros(3))
    _refused(kind, p, "corrupted or not a cisopt")


@pytest.mark.parametrize("kind", KINDS)
def test_pickled_member_is_not_loaded(kind, tmp_path):
    def edit(h, a):
        a["b1"] = np.array([{"evil": 1}], dtype=object)

    _refused(kind, _tamper(kind, tmp_path, edit, rehash=False), "corrupted")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("header", ["{not json", "[1, 2]", '{"schema": 1, "schema": 2}'],
                         ids=["bad-json", "not-an-object", "duplicate-key"])
def test_header_not_one_json_object(kind, header, tmp_path):
    key = KINDS[kind][1]
    _, arrays = _read(KINDS[kind][0], key)
    p = tmp_path / "header.npz"
    np.savez(p, **{key: np.array(header)}, **arrays)
    _refused(kind, p, "header is not")


@pytest.mark.parametrize("kind", KINDS)
def test_header_missing(kind, tmp_path):
    key = KINDS[kind][1]
    _, arrays = _read(KINDS[kind][0], key)
    p = tmp_path / "noheader.npz"
    np.savez(p, **arrays)
    _refused(kind, p, f"no '{key}' header")


@pytest.mark.parametrize("kind", KINDS)
def test_old_schema_is_refused_with_what_to_do(kind, tmp_path):
    old = "cisopt.region/1" if kind == "region" else "cisopt.policy/1"

    def edit(h, a):
        h["schema"] = old

    msg = _refused(kind, _tamper(kind, tmp_path, edit, rehash=True), f"schema '{old}'")
    assert ("cisopt train-region" in msg) if kind == "region" else ("save_policy" in msg)


# ------------------------------------------- array edits, with and without the hash
def _dtype_view(kind):
    weight, view = KINDS[kind][5], KINDS[kind][6]

    def edit(h, a):
        a[weight] = a[weight].view(view)  # same bytes, same shape: the old hash matched
    return edit


def _big_endian(kind):
    weight = KINDS[kind][5]

    def edit(h, a):
        a[weight] = a[weight].view(a[weight].dtype.newbyteorder(">"))
    return edit


def _reshape(kind):
    weight = KINDS[kind][5]

    def edit(h, a):
        a[weight] = a[weight].reshape(a[weight].shape[::-1] if kind == "policy"
                                      else (a[weight].shape[0] // 2, -1))
    return edit


def _drop(kind):
    def edit(h, a):
        del a["b1"]
    return edit


def _add(kind):
    def edit(h, a):
        a["W9"] = np.zeros((2, 2), dtype=KINDS[kind][4])
    return edit


def _nan(kind):
    weight = KINDS[kind][5]

    def edit(h, a):
        a[weight] = a[weight].copy()
        a[weight][0, 0] = np.nan
    return edit


def _inf(kind):
    def edit(h, a):
        a["b0"] = a["b0"].copy()
        a["b0"][0] = np.inf
    return edit


ARRAY_EDITS = {
    # name: (edit factory, what refuses the self-consistent (re-hashed) file)
    "dtype-view": (_dtype_view, "has dtype <i"),
    "big-endian-view": (_big_endian, "has dtype >f"),
    "reshape": (_reshape, "shape"),
    "drop-array": (_drop, r"arrays missing \['b1'\]"),
    "add-array": (_add, r"unexpected \['W9'\]"),
    "nan-weight": (_nan, "non-finite"),
    "inf-bias": (_inf, "non-finite"),
}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("edit", ARRAY_EDITS)
def test_array_edit_keeping_the_recorded_hash(kind, edit, tmp_path):
    p = _tamper(kind, tmp_path, ARRAY_EDITS[edit][0](kind), rehash=False)
    _refused(kind, p, "does not match its recorded SHA-256")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("edit", ARRAY_EDITS)
def test_array_edit_with_a_recomputed_hash_fails_the_value_checks(kind, edit, tmp_path):
    p = _tamper(kind, tmp_path, ARRAY_EDITS[edit][0](kind), rehash=True)
    _refused(kind, p, ARRAY_EDITS[edit][1])


def test_region_in_std_zero_with_recomputed_hash(tmp_path):
    def edit(h, a):
        a["in_std"] = a["in_std"].copy()
        a["in_std"][1] = 0.0

    _refused("region", _tamper("region", tmp_path, edit, rehash=False), "SHA-256")
    _refused("region", _tamper("region", tmp_path, edit, rehash=True), r"in_std must be > 0")


def test_region_negative_in_std_with_recomputed_hash(tmp_path):
    def edit(h, a):
        a["in_std"] = -a["in_std"]

    _refused("region", _tamper("region", tmp_path, edit, rehash=True), r"in_std must be > 0")


# ------------------------------------------------------------- header edits
def _set(path: str, value):
    """An edit that sets the header field at dotted ``path`` (``"metadata.config.x"``)."""
    def edit(h, a):
        node, *keys = [h, *path.split(".")]
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return edit


REGION_HEADER_EDITS = {
    # name: (edit, match of the refusal with a recomputed hash, or None: self-consistent)
    "tau=0.05": (_set("tau", 0.05), "below the tau calibrated"),
    "tau=0": (_set("tau", 0.0), r"tau must be a probability in \(0, 1\)"),
    "tau=1": (_set("tau", 1.0), r"tau must be a probability in \(0, 1\)"),
    "tau=nan": (_set("tau", float("nan")), r"tau must be a probability"),
    "tau-as-string": (_set("tau", "0.95"), r"tau must be a probability"),
    "tau=true": (_set("tau", True), r"tau must be a probability"),
    "activation": (_set("activation", "relu"), "activation must be one of"),
    "n_layers": (_set("n_layers", 2), r"unexpected \['W2', 'b2'\]"),
    "n_layers-bool": (_set("n_layers", True), "n_layers must be an integer"),
    "domain-wider": (_set("domain.vd", [50.0, 200.0]), "reaches beyond the box it was trained"),
    "domain-empty": (_set("domain.id", [20.0, -20.0]), "low < high"),
    "domain-keys": (_set("domain", {"vd": [100.0, 200.0]}), "domain must be a table"),
    "vd-below-zero": (_set("domain.vd", [-10.0, 200.0]), "reaches beyond|above 0 V"),
    "params-unknown": (_set("params.Lgg", 0.01), "params"),
    "params-type": (_set("params.Lg", "big"), "params"),
    "domain-ints": (_set("domain.vd", [100, 200]), r"\['domain'\] are not in the form cisopt"),
    "extra-field": (_set("note", "hi"), r"unexpected \['note'\]"),
    "metadata-not-a-table": (_set("metadata", [1]), "metadata must be a dict"),
    # self-consistent: loads (see test_self_consistent_region_is_trusted_and_recorded)
    "tau=0.95": (_set("tau", 0.95), None),
    "params-Lg": (_set("params.Lg", 0.01), None),
    "params-int": (_set("params.Vdc", 500), None),
    "metrics": (_set("metadata.metrics.evaluation.at_tau.accuracy", 1.0), None),
}


@pytest.mark.parametrize("edit", REGION_HEADER_EDITS)
def test_region_header_edit_keeping_the_recorded_hash(edit, tmp_path):
    p = _tamper("region", tmp_path, REGION_HEADER_EDITS[edit][0], rehash=False)
    _refused("region", p, "does not match its recorded SHA-256")


@pytest.mark.parametrize("edit", REGION_HEADER_EDITS)
def test_region_header_edit_with_a_recomputed_hash(edit, tmp_path):
    change, match = REGION_HEADER_EDITS[edit]
    p = _tamper("region", tmp_path, change, rehash=True)
    if match is not None:
        _refused("region", p, match)
        return
    region = StabilityRegion.load(p)  # self-consistent: trusted, but not the shipped file
    assert region.sha256 != _shipped_sha("region")
    assert region.sha256 == json.loads(str(np.load(p)["meta"]))["sha256"]


def test_tau_005_forged_with_its_calibration_record(tmp_path):
    """The attack of issue 13: tau = 0.05. Refused while the hashed calibration record says
    otherwise; a forger who rewrites that record too makes a self-consistent file.

    cisopt then trusts it - nothing in a file can prove it was not retrained that way -
    and what protects the user is provenance: its hash, computed from what was loaded,
    differs from the shipped one and is what cisopt records.
    """
    edit = _set("tau", 0.05)
    _refused("region", _tamper("region", tmp_path, edit, rehash=True), "below the tau calibrated")

    def forge(h, a):
        edit(h, a)
        h["metadata"]["metrics"]["calibration"]["tau"] = 0.05

    p = _tamper("region", tmp_path, forge, rehash=True)
    forged = StabilityRegion.load(p)
    assert forged.tau == 0.05
    assert forged.sha256 != _shipped_sha("region")
    # what it can do: a truly unstable point between the two boundaries (on the segment from
    # the safe (13.1, -6.3) A to its unstable (18, -8.7) A, P(stable) = 0.4) now reads
    # as safe, where the shipped file refuses it
    point = [(171.5, 14.0163, -6.7488)]
    assert not eigen_stability(point).stable[0]
    assert forged.is_safe(point).tolist() == [True]
    assert StabilityRegion.load(default_region_path()).is_safe(point).tolist() == [False]
    # ... but never outside the domain, whatever tau says
    assert forged.is_safe([(90.0, 0.0, 0.0), (171.5, 25.0, 0.0)]).tolist() == [False, False]


def test_domain_forged_with_its_training_record_is_self_consistent(tmp_path):
    def forge(h, a):
        h["domain"]["vd"] = [50.0, 200.0]
        h["metadata"]["config"]["vd_range"] = [50.0, 200.0]

    forged = StabilityRegion.load(_tamper("region", tmp_path, forge, rehash=True))
    assert forged.domain[0] == (50.0, 200.0)
    assert forged.sha256 != _shipped_sha("region")


POLICY_HEADER_EDITS = {
    "obs_dim": (_set("obs_dim", 5), "header says 5 observations"),
    "action_dim": (_set("action_dim", 1), "-> 1 actions"),
    "n_layers": (_set("n_layers", 2), "arrays missing"),
    "obs_dim-string": (_set("obs_dim", "6"), "obs_dim must be a positive integer"),
    "projector-empty": (_set("projector", ""), "projector must be a non-empty string"),
    "config-not-a-table": (_set("config", "x"), "config must be a table"),
    "config-system-type": (_set("config.system", 3), "config.system must be a system name"),
    "extra-field": (_set("trained_on", "paper"), r"unexpected \['trained_on'\]"),
    # self-consistent: loads (see test_self_consistent_policy_is_recorded_as_loaded)
    "projector": (_set("projector", "none"), None),
    "config-system": (_set("config.system", "pq-lcl"), None),
}


@pytest.mark.parametrize("edit", POLICY_HEADER_EDITS)
def test_policy_header_edit_keeping_the_recorded_hash(edit, tmp_path):
    p = _tamper("policy", tmp_path, POLICY_HEADER_EDITS[edit][0], rehash=False)
    _refused("policy", p, "does not match its recorded SHA-256")


@pytest.mark.parametrize("edit", POLICY_HEADER_EDITS)
def test_policy_header_edit_with_a_recomputed_hash(edit, tmp_path):
    change, match = POLICY_HEADER_EDITS[edit]
    p = _tamper("policy", tmp_path, change, rehash=True)
    if match is not None:
        _refused("policy", p, match)
        return
    pol = load_policy(p)
    assert pol.sha256 != _shipped_sha("policy")


def test_self_consistent_policy_is_recorded_as_loaded(tmp_path):
    """A re-hashed policy claiming another projector and system: the compare manifest
    records what was loaded - the forged claims and the forged file's own hash."""
    from cisopt.benchmark import CompareConfig, compare

    def forge(h, a):
        h["projector"] = "none"
        h["config"]["system"] = "pq-lcl"
        a["b2"] = a["b2"] + np.float32(0.25)  # and other behaviour

    p = _tamper("policy", tmp_path, forge, rehash=True)
    res = compare(CompareConfig(controllers=("safe-td3-bisection",), episodes=1,
                                episode_steps=1, figures=False, backend="serial",
                                agents={"safe-td3-bisection": str(p)}))
    rec = res.manifest["agents"]["safe-td3-bisection"]
    assert rec["sha256"] == load_policy(p).sha256 != _shipped_sha("policy")
    assert rec["sha256"] == json.loads(str(np.load(p)["header"]))["sha256"]
    assert rec["trained_behind"] == "none" and rec["trained_on"] == "pq-lcl"
    # the shipped agent is recorded with the shipped file's hash
    res = compare(CompareConfig(controllers=("safe-td3-bisection",), episodes=1,
                                episode_steps=1, figures=False, backend="serial"))
    assert res.manifest["agents"]["safe-td3-bisection"]["sha256"] == _shipped_sha("policy")


# --------------------------------------------------------- hashes and round trips
@pytest.mark.parametrize("kind", KINDS)
def test_recorded_hash_is_computed_from_the_loaded_content(kind, tmp_path):
    obj = KINDS[kind][2](KINDS[kind][0])
    header, arrays = _read(KINDS[kind][0], KINDS[kind][1])
    recorded = header.pop("sha256")
    assert obj.sha256 == recorded == content_sha256(header, arrays)
    # a re-save round-trips the content and the hash
    back = KINDS[kind][2](obj.save(tmp_path / "again.npz"))
    assert back.sha256 == obj.sha256


def test_hash_covers_name_dtype_shape_and_header():
    a = {"W0": np.arange(6, dtype=np.float64).reshape(2, 3)}
    base = content_sha256({"tau": 0.9}, a)
    assert content_sha256({"tau": 0.9}, {"W0": a["W0"].view(np.int64)}) != base
    assert content_sha256({"tau": 0.9}, {"W0": a["W0"].reshape(3, 2)}) != base
    assert content_sha256({"tau": 0.9}, {"W1": a["W0"]}) != base
    assert content_sha256({"tau": 0.9}, {**a, "b0": np.zeros(0)}) != base
    assert content_sha256({"tau": 0.91}, a) != base
    assert content_sha256({"tau": 0.9, "x": None}, a) != base
    # canonical: key order, byte order and memory layout do not matter
    assert content_sha256({"tau": 0.9}, {"W0": a["W0"].astype(">f8")}) == base
    assert content_sha256({"tau": 0.9}, {"W0": np.asfortranarray(a["W0"])}) == base
    assert content_sha256({"b": 1, "a": 2}, {}) == content_sha256({"a": 2, "b": 1}, {})


# ------------------------------------------------------------------- the CLI
def test_cli_project_refuses_a_tampered_model(tmp_path, capsys):
    from cisopt.cli import main

    p = _tamper("region", tmp_path, _set("tau", 0.05), rehash=False)
    code = main(["project", "--method", "bisection", "--model", str(p), "--vd", "171.5",
                 "--id", "18", "--iq=-8.7"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and str(p) in err and "SHA-256" in err, err
    p = _tamper("region", tmp_path, _nan("region"), rehash=True)
    assert main(["project", "--method", "bisection", "--model", str(p), "--vd", "171.5",
                 "--id", "18", "--iq=-8.7"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and "non-finite" in err, err


def test_cli_compare_refuses_a_tampered_policy(tmp_path, capsys):
    from cisopt.cli import main

    p = _tamper("policy", tmp_path, _dtype_view("policy"), rehash=True)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[compare]\ncontrollers = ["safe-td3-bisection"]\n'
                   f'[compare.agents]\nsafe-td3-bisection = "{p}"\n')
    out = tmp_path / "out"
    assert main(["compare", "--config", str(cfg), "--no-figures", "--output", str(out)]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1 and str(p) in errors[0] and "dtype" in errors[0], errors
    assert not (out / "results.csv").exists()
