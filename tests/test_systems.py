"""Every benchmark preset checked against itself and against closed-form physics.

One suite parametrized over all presets of :mod:`cisopt.model.systems`
(issue 7, item 3): equilibrium, linearization vs finite differences of the
nonlinear model, eigenvalues vs python-control and vs the full generalized
Nyquist criterion, analytic vs injected impedance, time-domain growth of a
small kick vs the rightmost eigenvalue, and the static (real-eigenvalue) limit
derived in closed form from phasors.
"""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model import GridFollowingVSC, VSCParams
from cisopt.model.gnc import gnc_full
from cisopt.model.impedance import (
    grid_impedance,
    impedance_analytic,
    impedance_by_injection,
    impedance_time_domain,
)
from cisopt.model.simulate import simulate
from cisopt.model.stability import eigen_stability
from cisopt.model.systems import SYSTEMS, system_of, system_params
from cisopt.testing import fd_jacobian

NAMES = list(SYSTEMS)
OPS = [(151.5, 10.0, -5.0), (111.6, -12.0, 8.0), (171.5, 15.0, 3.0)]


@pytest.fixture(scope="module", params=NAMES)
def system(request):
    return request.param, GridFollowingVSC(system_params(request.param))


# ----------------------------------------------------------- composition
def test_presets_carry_their_elements():
    assert system_of(system_params("paper")) == "paper"
    for name in NAMES:
        m = GridFollowingVSC(system_params(name))
        assert system_of(m.params) == name
        extra = {"dc-link": 2, "pq": 4, "pq-lcl": 4}.get(name, 0)
        assert m.nx == m.nx_core + extra
        assert m.nx_closed == m.nx + (4 if "lcl" in name else 0)


@pytest.mark.parametrize("op", OPS)
def test_equilibrium_is_a_fixed_point(system, op):
    _, m = system
    ss = m.steady_state(op)
    dx, v = m.closed_loop_dynamics(ss.x_closed, ss.vg, ss.ref)
    assert np.allclose(v, [op[0], 0.0], atol=1e-9)
    assert np.abs(dx).max() < 1e-6 * max(1.0, np.abs(ss.x_closed).max())


def test_lcl_steady_state_from_phasors():
    # Independent: complex phasors, capacitor branch Rd + 1/(j w0 Cf) at the PCC.
    p = system_params("lcl")
    vd, id_, iq = 151.5, 10.0, -5.0
    ss = GridFollowingVSC(p).steady_state((vd, id_, iq))
    i_cap = vd / (p.Rd + 1.0 / (1j * p.w0 * p.Cf))
    ig = complex(id_, iq) - i_cap
    vg = vd - (p.Rg + 1j * p.w0 * p.Lg) * ig
    assert ss.vg_amplitude == pytest.approx(abs(vg), rel=1e-12)
    assert complex(*ss.x_net[2:4]) == pytest.approx(ig, rel=1e-12)


@pytest.mark.parametrize("op", OPS)
def test_linearization_matches_finite_differences(system, op):
    _, m = system
    ss = m.steady_state(op)
    A, B, _ = m.linearize(op)
    Afd = fd_jacobian(lambda x: m.converter_dynamics(x, ss.v, ss.ref), ss.x)
    Bfd = fd_jacobian(lambda v: m.converter_dynamics(ss.x, v, ss.ref), ss.v)
    assert np.abs(A[0] - Afd).max() < 1e-7 * np.abs(A[0]).max()
    assert np.abs(B[0] - Bfd).max() < 1e-7 * max(1.0, np.abs(B[0]).max())
    Acl = m.closed_loop_matrix(op)[0]
    Acl_fd = fd_jacobian(lambda x: m.closed_loop_dynamics(x, ss.vg, ss.ref)[0], ss.x_closed)
    assert np.abs(Acl - Acl_fd).max() < 1e-7 * np.abs(Acl).max()


# --------------------------------------------------------- ground truth
def test_eigenvalues_match_python_control(system, random_ops):
    _, m = system
    sel = random_ops[:10]
    r = eigen_stability(sel, model=m, return_poles=True)
    for k, op in enumerate(sel):
        poles = m.closed_loop_state_space(op).poles()
        assert np.allclose(np.sort_complex(poles), np.sort_complex(r.poles[k]),
                           rtol=1e-8, atol=1e-6)


def test_eigenvalues_agree_with_the_full_gnc(system, random_ops):
    name, m = system
    sel = random_ops[:400]
    e = eigen_stability(sel, model=m)
    g = gnc_full(sel, model=m)
    assert g.resolved.all()
    assert 0.2 < e.stable.mean() < 0.95, name  # both classes present
    assert (e.stable == g.stable).all()


def test_injected_impedance_matches_analytic(system):
    _, m = system
    f = [2.0, 37.0, 310.0, 2900.0]
    Za = impedance_analytic(OPS, f, model=m)
    for inj in ("voltage", "current"):
        Zi = impedance_by_injection(OPS, f, model=m, injection=inj)
        assert np.abs(Zi - Za).max() < 1e-7 * np.abs(Za).max()


def test_lcl_network_impedance_from_phasors():
    # Zg' = Lg || (Rd + 1/Cf) in the dq frame: a positive-sequence phasor at
    # dq frequency f sees s + j w0, so the (d + j q) component is the scalar
    # parallel impedance at s + j w0.
    p = system_params("lcl")
    f = np.array([3.0, 80.0, 900.0])
    Z = grid_impedance(f, p)
    e_plus = np.array([1.0, -1j]) / np.sqrt(2)  # eigenvector of J with eigenvalue +j
    for k, fk in enumerate(f):
        sp = 2j * np.pi * fk + 1j * p.w0
        zg, zc = sp * p.Lg + p.Rg, p.Rd + 1.0 / (sp * p.Cf)
        par = zg * zc / (zg + zc)
        assert Z[k] @ e_plus == pytest.approx(par * e_plus, rel=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dc-link", "pq-lcl"])
def test_time_domain_impedance_matches_analytic(name):
    p = system_params(name)
    op = (151.5, 10.0, -5.0)
    f = [10.0, 45.0, 300.0]  # integer multiples >= 2 of 1/window = 5 Hz
    td = impedance_time_domain(op, f, p, settle=3.0, window=0.2)
    Za = impedance_analytic([op], f, p)[0]
    assert np.abs(td.Z - Za).max() < 0.03 * np.abs(Za).max()


# Per preset: a weakly unstable and a weakly stable point whose rightmost
# eigenvalue is well separated from the next mode.
GROWTH_POINTS = {
    "paper": [(126.3, 7.6, -16.1), (121.5, -2.0, -13.6)],
    "dc-link": [(186.0, -1.2, -8.1), (146.3, -8.7, -7.4)],
    "pq": [(150.9, -5.0, -12.8), (153.1, 15.4, -15.2)],
    "pq-lcl": [(185.9, -6.7, -12.4), (153.1, 15.4, -15.2)],
    "lcl": [(136.4, 6.5, -14.8), (121.5, -2.0, -13.6)],
}


@pytest.mark.parametrize("name,op", [(n, op) for n, ops in GROWTH_POINTS.items() for op in ops])
def test_time_domain_growth_matches_the_rightmost_eigenvalue(name, op):
    p = system_params(name)
    sigma = -eigen_stability([op], p).margin[0]
    assert 0.3 < abs(sigma) < 1.6  # the point is near the boundary as chosen
    res = simulate(op, 3.0, p, kick=0.2)
    assert res.growth_rate == pytest.approx(sigma, abs=0.05)
    assert np.sign(res.growth_rate) == np.sign(sigma)


# --------------------------------------------------------- static limit
def _static_determinant(name: str, p: VSCParams, op) -> float:
    """Closed-form determinant of the quasi-static loop, normalized by the stiff grid.

    At a zero eigenvalue every derivative vanishes: the current integrators
    hold the PLL-frame current at its reference, the PLL holds vq = 0 in its
    frame, the outer integrators hold their measured quantities. With
    complex phasors (x = xd + j xq), a rotation theta of the PLL frame and
    changes a + j b of the PLL-frame current reference,

        di = (a + j b) + j theta i0,   dv = Zth di,   dv_c = dv - j theta v0,

    ``Zth`` the network seen from the PCC at the fundamental. The conditions
    are Im dv_c = 0 plus, per outer loop, d(e . i) = 0 (DC link, id* free)
    or dP = dQ = 0 (P/Q loops, id* and iq* free); the bare current loop has
    a = b = 0. Singular conditions = a real eigenvalue at 0. The sign is
    normalized by the same determinant on a stiff grid (Zth = 0, stable).
    """
    vd, id_, iq = op
    i0 = complex(id_, iq)
    zg = p.Rg + 1j * p.w0 * p.Lg
    if p.lcl:
        zc = p.Rd + 1.0 / (1j * p.w0 * p.Cf)
        zg = zg * zc / (zg + zc)

    def matrix(zth: complex) -> np.ndarray:
        cols = {"theta": 1j * i0, "a": 1.0, "b": 1j}
        unknowns = ["theta"] + (["a"] if p.dc_link or p.outer_pq else []) + (
            ["b"] if p.outer_pq else [])
        rows = []
        for u in unknowns:
            di = cols[u]
            dv = zth * di
            dvc = dv - (1j * vd if u == "theta" else 0.0)
            r = [dvc.imag]
            s_lin = dv * np.conj(i0) + vd * np.conj(di)  # d(v conj(i)) = dP - j dQ
            if p.dc_link:
                # e = v + (Rf + j w0 Lf) i at steady state: d(e . i) = dP + 2 Rf Re(i0 conj(di))
                r.append(s_lin.real + 2 * p.Rf * (i0 * np.conj(di)).real)
            if p.outer_pq:
                r += [s_lin.real, -s_lin.imag]
            rows.append(r)
        return np.array(rows).T

    return float(np.linalg.det(matrix(zg)) / np.linalg.det(matrix(0.0)))


def test_static_limit_in_closed_form(system, random_ops):
    name, m = system
    sel = random_ops[:3000]
    r = eigen_stability(sel, model=m, return_poles=True)
    real = np.abs(r.poles.imag) < 1e-9 * np.maximum(1.0, np.abs(r.poles))
    n_pos_real = (real & (r.poles.real > 0)).sum(axis=1)
    delta = np.array([_static_determinant(name, m.params, op) for op in sel])
    clear = np.abs(delta) > 1e-3
    beyond = clear & (delta < 0)
    # Past the static limit an odd number of real eigenvalues is in the RHP
    # (unstable, a real mode); on its near side an even number.
    assert beyond.sum() > 25, name
    assert not r.stable[beyond].any()
    assert np.all(n_pos_real[beyond] % 2 == 1)
    assert np.all(n_pos_real[clear & (delta > 0)] % 2 == 0)


def test_paper_static_limit_is_the_known_one():
    p = system_params("paper")
    op = (150.0, 4.0, -9.0)
    assert _static_determinant("paper", p, op) * 150.0 == pytest.approx(
        150.0 + p.w0 * p.Lg * -9.0, rel=1e-12)


# --------------------------------------------------------------- bad input
@pytest.mark.parametrize("over,needle", [
    ({"dc_link": True, "outer_pq": True}, "enable at most one"),
    ({"lcl": True, "Rd": 0.0}, "Rd must be > 0"),
    ({"lcl": True, "Lg": 0.0}, "Lg must be > 0"),
    ({"dc_link": True, "ki_dc": 0.0}, "ki_dc must be > 0"),
    ({"Cf": -1e-6}, "Cf must be a finite number > 0"),
    ({"outer_pq": "yes"}, "outer_pq must be true or false"),
])
def test_bad_element_parameters_name_the_field(over, needle):
    with pytest.raises(InvalidParameterError, match=needle):
        VSCParams(**over)


def test_unknown_system_suggests_the_nearest():
    with pytest.raises(InvalidParameterError, match="did you mean 'pq-lcl'"):
        system_params("pq_lcl")


def test_param_overrides_apply_after_the_preset():
    p = system_params("pq-lcl", ["Rd=3.0", "ki_p=0.2"])
    assert (p.outer_pq, p.lcl, p.Rd, p.ki_p) == (True, True, 3.0, 0.2)


def test_dc_link_crossover_is_about_10_hz():
    # Loop vd Kp / (Cdc Vdc s) (PI zero far below): crossover ~ vd Kp / (2 pi Cdc Vdc).
    p = system_params("dc-link")
    fc = 111.6 * p.kp_dc / (2 * np.pi * p.Cdc * p.Vdc)
    assert fc == pytest.approx(9.9, abs=0.1)
    # and the DC link adds its two modes below 40 Hz to the paper's closed loop
    op = [(111.6, 5.0, 0.0)]

    def slow(params):
        poles = eigen_stability(op, params, return_poles=True).poles[0]
        return int((np.abs(poles) < 2 * np.pi * 40.0).sum())

    assert slow(p) == slow(system_params("paper")) + 2


# ------------------------------------------------------- pipeline (--system)
def test_cli_label_on_a_preset_matches_the_eigenvalues(capsys):
    import json

    from cisopt.cli import main

    op = (151.5, 4.0, -12.0)  # inside pq-lcl's unstable ~10 Hz island, stable on the paper's
    assert eigen_stability([op], system_params("paper")).stable[0]
    for method in ("eigen", "gnc", "dnn2"):
        assert main(["label", "--system", "pq-lcl", "--vd", "151.5", "--id", "4", "--iq", "-12",
                     "--method", method, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["stable"] in ("False", False, "0", 0), method


def test_region_for_another_system_is_refused(capsys):
    from cisopt.cli import main
    from cisopt.region.region import default_region_path

    assert main(["region", "--system", "pq", "--model",
                 str(default_region_path(system_params("pq-lcl")))]) == 2
    assert "trained for other system parameters" in capsys.readouterr().err
    # an element combination without a preset has no shipped region: the error says what to do
    assert main(["region", "--param", "dc_link=true", "--param", "lcl=true"]) == 2
    err = capsys.readouterr().err
    assert "no region model is shipped for system 'custom'" in err and "train-region" in err


def test_project_and_bench_on_a_preset(tmp_path, capsys):
    import json

    from cisopt.cli import main

    assert main(["project", "--system", "pq-lcl", "--method", "nlp", "--vd", "151.5", "--id",
                 "4", "--iq", "-12"]) == 0
    assert "projected" in capsys.readouterr().out
    out = tmp_path / "bench.json"
    assert main(["bench", "projection", "--system", "pq-lcl", "--n", "30", "--oracle-n", "2",
                 "--methods", "bisection", "qp", "oracle", "--output", str(out)]) == 0
    rows = {r["method"]: r for r in json.loads(out.read_text())}
    assert rows["bisection"]["in_safe_set"] == 1.0 and rows["qp"]["in_safe_set"] == 1.0
    side = json.loads((tmp_path / "bench.json.manifest.json").read_text())
    assert side["config"]["params"]["lcl"] and side["config"]["params"]["outer_pq"]


def test_env_power_flow_behind_the_lcl_matches_the_model():
    # The environment's Thevenin power flow gives the PCC voltage at which the
    # model's steady state needs exactly the grid voltage the environment has.
    from cisopt.envs import ESSFrequencyEnv
    from cisopt.model import solve_pcc_voltage

    p = system_params("pq-lcl")
    env = ESSFrequencyEnv(vsc=p)
    env.reset(seed=0)
    for P, Q in ((1500.0, -500.0), (-1200.0, -300.0)):
        vth = env.scenario().vg[3]
        vd = solve_pcc_voltage(vth, P, Q, env.network.Z)
        ss = GridFollowingVSC(p).steady_state((vd, P / vd, Q / vd))
        assert ss.vg_amplitude == pytest.approx(vth / env.network.k, rel=1e-10)
    # and the complex form reduces to the reactance form
    assert solve_pcc_voltage(150.0, 1000.0, -800.0, 1j * 6.28) == pytest.approx(
        solve_pcc_voltage(150.0, 1000.0, -800.0, 6.28), rel=1e-12)


def test_compare_on_a_preset_records_where_agents_were_trained(tmp_path):
    from cisopt.benchmark import CompareConfig, compare

    cfg = CompareConfig(controllers=("no-ess", "safe-td3-bisection", "td3-limits",
                                     "td3-lagrangian"),
                        episodes=1, episode_steps=8, backend="serial", figures=False,
                        system="pq-lcl")
    res = compare(cfg)
    rows = [r for r in res.rows if r["controller"].startswith("safe-td3")]
    assert rows and all(r["truly_stable"] for r in rows)
    assert res.manifest["config"]["system"] == "pq-lcl"
    native = res.manifest["agents"]["safe-td3-bisection"]  # shipped for pq-lcl
    assert (native["trained_on"], native["run_on"]) == ("pq-lcl", "pq-lcl")
    assert "/pq-lcl/" in native["policy"]
    limits = res.manifest["agents"]["td3-limits"]  # shipped for pq-lcl too
    assert (limits["trained_on"], limits["run_on"]) == ("pq-lcl", "pq-lcl")
    paper = res.manifest["agents"]["td3-lagrangian"]  # none shipped for pq-lcl: the paper's
    assert (paper["trained_on"], paper["run_on"]) == ("paper", "pq-lcl")
    with pytest.raises(InvalidParameterError, match="did you mean 'dc-link'"):
        CompareConfig(system="dc_link")


def test_train_agent_on_a_preset(tmp_path):
    from cisopt.cli import main

    out = tmp_path / "agent"
    assert main(["train-agent", "--system", "pq-lcl", "--projector", "qp", "--steps", "120",
                 "--output", str(out)]) == 0
    import json

    man = json.loads((out / "manifest.json").read_text())
    assert man["config"]["system"] == "pq-lcl"


def test_cli_scan_on_a_preset(tmp_path):
    from cisopt.cli import main
    from cisopt.model.scan import load_scan

    out = tmp_path / "scan.npz"
    assert main(["scan", "--system", "pq-lcl", "--vd", "110:170:30", "--id=-10:10:10",
                 "--iq=-12:12:6", "--fp", "1:5:2", "--output", str(out)]) == 0
    res = load_scan(out)
    p = system_params("pq-lcl")
    assert (res.stable_eigen == eigen_stability(res.ops, p).stable).all()
    assert (res.stable_eigen == res.stable_gnc).all() and not res.stable_eigen.all()
    assert np.allclose(res.Z, impedance_analytic(res.ops, res.freqs, p))
    assert res.manifest["config"]["params"]["lcl"] is True


def test_agents_shipped_per_system():
    from cisopt.agents.policy import agents_dir, load_shipped_policy, shipped_agents
    from cisopt.benchmark import policy_path

    # one Safe-TD3 agent per projector trained on pq-lcl and the limits-only agent, its
    # cost-of-safety reference (three seeds each)
    assert shipped_agents("pq-lcl") == ["safe-td3-bisection", "safe-td3-nlp", "safe-td3-qp",
                                        "td3-limits"]
    for name, projector in (("safe-td3-bisection", "bisection"), ("safe-td3-nlp", "nlp"),
                            ("safe-td3-qp", "qp"), ("td3-limits", "limits")):
        pol = load_shipped_policy(name, "pq-lcl")
        assert pol.meta["config"]["system"] == "pq-lcl" and pol.projector == projector
        assert policy_path(name, {}, "pq-lcl") == (
            agents_dir("pq-lcl") / name / "seed-0" / "policy.npz")
    # the paper-trained Lagrangian (five seeds: its first seed's file) where none is shipped
    # for the system
    assert policy_path("td3-lagrangian", {}, "pq-lcl") == (
        agents_dir() / "td3-lagrangian" / "seed-0" / "policy.npz")
    with pytest.raises(InvalidParameterError, match="for system 'pq-lcl'"):
        load_shipped_policy("td3-lagrangian", "pq-lcl")
