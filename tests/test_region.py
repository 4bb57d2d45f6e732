"""The stability region: exports, persistence, determinism, metrics, a small train."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from cisopt.model import VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.region import RegionFileError, StabilityRegion, load_default_region
from cisopt.region.dnn2 import DNN2Config, region_from_net, train_dnn2
from cisopt.region.metrics import average_precision, classification_report, roc_auc
from cisopt.region.pipeline import RegionTrainConfig, train_region


def _random_region(seed=0, hidden=(16, 12)):
    rng = np.random.default_rng(seed)
    sizes = (3, *hidden, 1)
    weights = [(rng.normal(size=(o, i)) / np.sqrt(i), rng.normal(size=o) * 0.3)
               for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    return StabilityRegion(weights=weights, in_mean=np.array([150.0, 0.0, 0.0]),
                           in_std=np.array([29.0, 11.5, 11.5]), tau=0.7)


def _ops(n, seed=1):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(100, 200, n), rng.uniform(-20, 20, n),
                            rng.uniform(-20, 20, n)])


@pytest.fixture(scope="module")
def shipped():
    return load_default_region()


@pytest.mark.parametrize("which", ["random", "shipped"])
def test_numpy_torch_casadi_agree(which, shipped):
    region = _random_region() if which == "random" else shipped
    ops = _ops(50)
    z, g = region.grad_logit(ops)
    # torch autograd
    x = torch.as_tensor(ops, dtype=torch.float64).requires_grad_(True)
    zt = region.torch_logit(x)
    zt.sum().backward()
    assert np.allclose(zt.detach().numpy(), z, atol=1e-9, rtol=0)
    assert np.allclose(x.grad.numpy(), g, atol=1e-9, rtol=0)
    # CasADi: values and AD gradients to 1e-6 of torch
    import casadi as ca

    f = region.to_casadi()
    o = ca.SX.sym("o", 3)
    jac = ca.Function("j", [o], [ca.jacobian(f(o), o)])
    for k in range(ops.shape[0]):
        assert abs(float(f(ops[k])) - zt[k].item()) < 1e-6
        assert np.abs(np.array(jac(ops[k])).ravel() - x.grad.numpy()[k]).max() < 1e-6
    # finite differences of the numpy logit
    h = 1e-5
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        fd = (region.logit(ops + d) - region.logit(ops - d)) / (2 * h)
        assert np.allclose(fd, g[:, j], rtol=1e-5, atol=1e-6)


def test_probability_and_safe_set():
    region = _random_region()
    ops = _ops(200)
    p = region.probability(ops)
    assert np.allclose(p, 1 / (1 + np.exp(-region.logit(ops))))
    assert np.array_equal(region.is_safe(ops), p >= region.tau)
    assert np.array_equal(region.is_safe(ops, tau=0.3), p >= 0.3)


def test_save_load_round_trip(tmp_path):
    region = _random_region()
    region.metadata = {"note": "x", "metrics": {"a": 1.0}}
    path = region.save(tmp_path / "r.npz")
    back = StabilityRegion.load(path)
    ops = _ops(20)
    assert np.array_equal(back.logit(ops), region.logit(ops))
    assert back.tau == region.tau and back.params == region.params
    assert back.metadata["note"] == "x"


def test_load_errors_name_file_and_expectation(tmp_path):
    region = _random_region()
    path = region.save(tmp_path / "r.npz")
    with pytest.raises(RegionFileError, match="missing.npz.*does not exist"):
        StabilityRegion.load(tmp_path / "missing.npz")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(RegionFileError, match="corrupt.npz.*corrupted"):
        StabilityRegion.load(bad)
    with pytest.raises(RegionFileError, match="trained for other system parameters.*Lg"):
        StabilityRegion.load(path, VSCParams(Lg=0.01))
    # another schema version
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta["schema"] = "cisopt.region/0"
    old = tmp_path / "old.npz"
    np.savez(old, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(RegionFileError, match="old.npz.*schema 'cisopt.region/0'.*cisopt.region/2"):
        StabilityRegion.load(old)
    # tampered weights
    meta["schema"] = "cisopt.region/2"
    arrays["W0"] = arrays["W0"] + 1e-3
    tam = tmp_path / "tampered.npz"
    np.savez(tam, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(RegionFileError, match="tampered.npz.*SHA-256"):
        StabilityRegion.load(tam)


def test_dnn2_training_is_deterministic():
    ops = _ops(3000, seed=5)
    lab = eigen_stability(ops).stable
    cfg = DNN2Config(hidden=(16, 16), epochs=3, batch_size=512)
    a, _ = train_dnn2(ops, lab, cfg, seed=3)
    b, _ = train_dnn2(ops, lab, cfg, seed=3)
    c, _ = train_dnn2(ops, lab, cfg, seed=4)
    wa = region_from_net(a).weights
    wb = region_from_net(b).weights
    wc = region_from_net(c).weights
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(wa, wb, strict=True))
    assert not np.array_equal(wa[0][0], wc[0][0])


def test_metrics_against_brute_force():
    rng = np.random.default_rng(0)
    y = rng.random(300) < 0.7
    s = np.round(rng.random(300) + 0.3 * y, 2)  # ties included
    pos, neg = s[y], s[~y]
    brute_auc = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (
        pos.size * neg.size
    )
    assert abs(roc_auc(y, s) - brute_auc) < 1e-12
    ap = 0.0
    prev_rec = 0.0
    for t in np.unique(s)[::-1]:
        pred = s >= t
        tp = (pred & y).sum()
        rec = tp / y.sum()
        ap += (rec - prev_rec) * tp / pred.sum()
        prev_rec = rec
    assert abs(average_precision(y, s) - ap) < 1e-12
    rep = classification_report(y, s, 0.8)
    assert rep["false_safe_rate"] == ((s >= 0.8) & ~y).sum() / (~y).sum()


def test_config_from_toml(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('seed = 4\nlabel_source = "eigen"\n[dnn2]\nhidden = [32, 32]\nepochs = 5\n')
    cfg = RegionTrainConfig.from_toml(f)
    assert cfg.seed == 4 and cfg.dnn2.hidden == (32, 32) and cfg.dnn2.epochs == 5
    f.write_text("sed = 4\n")
    from cisopt.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="did you mean 'seed'"):
        RegionTrainConfig.from_toml(f)
    f.write_text('label_source = "paper"\n')
    with pytest.raises(InvalidParameterError, match="label_source must be one of"):
        RegionTrainConfig.from_toml(f)


def test_small_end_to_end_training():
    # A coarse scan, a short DNN1, a small DNN2: must still beat 98.5 %
    # accuracy against 20,000 held-out eigenvalue-labelled points, and the
    # calibrated tau admits no unstable calibration point.
    cfg = RegionTrainConfig(
        seed=1,
        scan_axes={"vd": "100:200:25", "id": "-20:20:10", "iq": "-20:20:5", "fp": "1:100:9"},
        dnn1=dataclasses.replace(RegionTrainConfig().dnn1, epochs=2, hidden=(16, 16)),
        n_uniform=20_000,
        n_boundary_seeds=20_000,
        dnn2=DNN2Config(hidden=(32, 32), epochs=15, batch_size=1024),
        n_calibration=5_000,
        n_evaluation=20_000,
        dnn1_eval_points=300,
        falsify_points=5_000,
    )
    region = train_region(cfg)
    ev = region.metadata["metrics"]["evaluation"]
    assert ev["at_0.5"]["n"] == 20_000
    assert ev["at_0.5"]["accuracy"] > 0.985
    cal = region.metadata["metrics"]["calibration"]
    assert region.tau > cal["max_p_truly_unstable"] and region.tau >= 0.5
    fal = cal["falsification"]
    assert fal["tau_out"] == region.tau >= fal["tau_in"]
    assert fal["rounds"][-1]["unstable"] == 0 or len(fal["rounds"]) == 8
    assert 0.0 <= region.metadata["metrics"]["dnn1_gnc_labels"]["agreement"] <= 1.0


def test_shipped_model_meets_its_recorded_targets(shipped):
    m = shipped.metadata["metrics"]["evaluation"]["at_tau"]
    assert m["n"] >= 20_000
    # the hardware facts hold for the learned region as well
    assert shipped.is_safe([(171.5, 13.1, -6.3)])[0]
    assert not shipped.is_safe([(171.5, 18.0, -8.7)])[0]
    # and a fresh, independent evaluation agrees with the recorded one
    ops = _ops(20_000, seed=99)
    truth = eigen_stability(ops, shipped.params).stable
    acc = (shipped.is_safe(ops) == truth).mean()
    assert abs(acc - m["accuracy"]) < 0.003


def test_pipeline_is_deterministic_for_a_seed():
    cfg = RegionTrainConfig(
        seed=2, train_dnn1=False, n_uniform=3000, n_boundary_seeds=2000,
        dnn2=DNN2Config(hidden=(8, 8), epochs=2, batch_size=512),
        n_calibration=1000, n_evaluation=1000, falsify_points=2000,
    )
    a, b = train_region(cfg), train_region(cfg)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
               for x, y in zip(a.weights, b.weights, strict=True))
    assert a.tau == b.tau  # (their sha256 differ: the metadata records wall-clock timings)
    assert a.domain == (cfg.vd_range, cfg.id_range, cfg.iq_range)  # the sampling box
    cfg2 = dataclasses.replace(cfg, vd_range=(120.0, 180.0))
    assert train_region(cfg2).domain[0] == (120.0, 180.0)
    assert a.metadata["train_data_sha256"] == b.metadata["train_data_sha256"]


def test_falsification_raises_tau_until_the_learned_boundary_is_truly_stable():
    # The shipped pq-lcl model at tau = 0.5: projections onto its level set
    # land on truly unstable points; falsify_tau must find them and raise tau
    # until a fresh level-set sample (another seed) holds (almost) none.
    from cisopt.model import GridFollowingVSC
    from cisopt.model.stability import eigen_stability
    from cisopt.model.systems import system_params
    from cisopt.region.pipeline import RegionTrainConfig, falsify_tau
    from cisopt.region.region import load_default_region

    region = load_default_region(system_params("pq-lcl"))
    cfg = RegionTrainConfig.from_dict(region.metadata["config"])
    low = dataclasses.replace(region, tau=0.5)
    model = GridFollowingVSC(region.params)

    def unstable_share_on_level_set(tau: float, seed: int) -> float:
        rng = np.random.default_rng(seed)
        lt = np.log(tau / (1 - tau))
        pool = rng.uniform([100, -20, -20], [200, 20, 20], (80_000, 3))
        z = region.logit(pool)
        a = pool[z >= lt][rng.integers((z >= lt).sum(), size=20_000)]
        b = pool[z < lt][rng.integers((z < lt).sum(), size=20_000)].copy()
        b[:, 0] = a[:, 0]
        for _ in range(32):
            m = 0.5 * (a + b)
            ins = region.logit(m) >= lt
            a = np.where(ins[:, None], m, a)
            b = np.where(ins[:, None], b, m)
        return float((~eigen_stability(a, model=model).stable).mean())

    before = unstable_share_on_level_set(0.5, 123)
    tau, report = falsify_tau(low, cfg, n_points=20_000)
    after = unstable_share_on_level_set(tau, 123)
    assert before > 0.01  # at 0.5 the learned boundary is false-safe in places
    assert tau > 0.5 and report["rounds"][-1]["unstable"] == 0
    assert after < 0.1 * before and after <= 2e-4


def test_outside_its_domain_the_learned_set_admits_nothing(shipped):
    from cisopt.model import label

    assert shipped.domain == ((100.0, 200.0), (-20.0, 20.0), (-20.0, 20.0))
    ops = np.array([(171.5, 13.1, -6.3), (99.9, 0.0, 0.0), (200.1, 0.0, 0.0),
                    (171.5, 20.5, 0.0), (171.5, 0.0, -20.5), (100.0, 20.0, -20.0)])
    inside = [True, False, False, False, False, True]
    assert shipped.in_domain(ops).tolist() == inside
    m = shipped.margin(ops)
    assert np.all(np.isneginf(m[~np.array(inside)])) and np.isfinite(m[inside]).all()
    assert not shipped.is_safe(ops)[1:5].any()
    # logit / probability stay the raw network; extrapolate=True gives its margin everywhere
    raw = shipped.logit(ops) - shipped.logit_tau
    assert np.array_equal(shipped.margin(ops, extrapolate=True), raw)
    assert np.array_equal(m[inside], raw[inside])
    assert np.isneginf(shipped.margin(ops[1:2], validate=False)[0])
    # the dnn2 label: a status, not a guess
    res = label(ops, method="dnn2")
    assert res.extra["in_domain"].tolist() == [int(x) for x in inside]
    assert res.stable.tolist() == [True, False, False, False, False, res.stable[5]]
    assert np.isnan(res.margin[1:5]).all() and np.isnan(res.extra["probability"][1:5]).all()
    assert np.isfinite(res.margin[[0, 5]]).all()
