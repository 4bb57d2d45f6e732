"""Plug-in families: one registry pattern, and third-party plug-ins through entry points.

A small plug-in package is written and installed (``pip install --target``)
in the test; its projector, controller, label method and system then appear
in the registries, in the CLI's choices, and run end to end.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cisopt.benchmark import CONTROLLERS, CompareConfig, compare
from cisopt.cli import build_parser
from cisopt.errors import InvalidParameterError
from cisopt.model import LABEL_METHODS, SYSTEMS, eigen_stability, label, system_params
from cisopt.projection import PROJECTORS, Projector, Status, make_projector, register_projector
from cisopt.registry import PluginError, Registry
from cisopt.testing import check_projector

PLUGIN = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "cisopt-demo-plugin"
        version = "0.1.0"

        [project.entry-points."cisopt.projectors"]
        radial = "cisopt_demo_plugin:RadialProjector"

        [project.entry-points."cisopt.controllers"]
        half-droop-radial = "cisopt_demo_plugin:HALF_DROOP"

        [project.entry-points."cisopt.label_methods"]
        eigen-margin-1 = "cisopt_demo_plugin:label_with_margin"

        [project.entry-points."cisopt.systems"]
        weak-grid = "cisopt_demo_plugin:WEAK_GRID"
    """,
    "cisopt_demo_plugin/__init__.py": '''
        """A third-party package extending cisopt through its public API only."""

        import numpy as np

        from cisopt.baselines import Droop
        from cisopt.benchmark import ControllerSpec
        from cisopt.model import LabelResult, SystemPreset, eigen_stability
        from cisopt.projection import Bounds, HookResult, Projector


        class RadialProjector(Projector):
            """Shrink the tentative current towards zero until it is admissible."""

            name = "radial"
            fallback_method = None

            def _project(self, i_u, b: Bounds) -> HookResult:
                n = len(i_u)
                out, ok = i_u.copy(), np.ones(n, dtype=bool)
                evals, iters = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
                for k in range(n):
                    bk = b[k]
                    x = bk.clip(i_u[k])
                    evals[k] += 1
                    if self.margin(bk.vd, x[None])[0] < 0:
                        x, e, found = self.bisect_to_feasible(bk.vd, x, None, bk, steps=40)
                        evals[k] += e
                        ok[k] = found
                    out[k] = x
                return HookResult(out, ok, evals, iters, [""] * n)


        def _half_droop(cfg, spec):
            return Droop(k_p=0.5 * cfg["droop_gain"], k_q=0.0)


        HALF_DROOP = ControllerSpec(_half_droop, "radial", description="half droop, radial filter")


        def label_with_margin(ops, model, margin=1.0):
            r = eigen_stability(ops, model=model)
            return LabelResult("eigen-margin-1", ops, r.margin >= margin, r.margin - margin)


        WEAK_GRID = SystemPreset("the paper's converter on a 25 mH grid", {"Lg": 0.025})
    ''',
}


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> Path:
    """Build and install the plug-in package into a folder; put it on sys.path."""
    root = tmp_path_factory.mktemp("plugin")
    src, site = root / "src", root / "site"
    for rel, text in PLUGIN.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(textwrap.dedent(text).lstrip())
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--no-index", "--target", str(site), str(src)],
                   check=True, capture_output=True)
    sys.path.insert(0, str(site))
    registries = (PROJECTORS, CONTROLLERS, LABEL_METHODS, SYSTEMS)
    for reg in registries:
        reg.reload_plugins()
    yield site
    sys.path.remove(str(site))
    for reg in registries:
        reg.reload_plugins()
    for mod in [m for m in sys.modules if m.startswith("cisopt_demo_plugin")]:
        del sys.modules[mod]


def _cli(site: Path, *args: str, tmp: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get(
        "PYTHONPATH", "")]), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "cisopt", *args], capture_output=True,
                          text=True, env=env, cwd=tmp, check=False)


# ----------------------------------------------------------------- registry
def test_registry_names_order_and_did_you_mean():
    assert list(PROJECTORS)[:6] == ["bisection", "nlp", "qp", "limits", "oracle", "none"]
    assert {"paper", "dc-link", "pq", "pq-lcl", "lcl"} <= set(SYSTEMS)
    assert {"eigen", "gnc", "gnc-band", "dnn2"} <= set(LABEL_METHODS)
    with pytest.raises(InvalidParameterError, match="did you mean 'bisection'"):
        make_projector("bisectoin")
    with pytest.raises(InvalidParameterError, match="did you mean 'droop'"):
        CompareConfig(controllers=("drop",))
    with pytest.raises(InvalidParameterError, match="unknown system"):
        system_params("paperr")
    reg = Registry("thing")
    reg.register("a", 1)
    with pytest.raises(InvalidParameterError, match="already registered"):
        reg.register("a", 2)


def test_registry_refuses_the_wrong_kind():
    with pytest.raises(InvalidParameterError, match="subclass of cisopt.projection.Projector"):
        PROJECTORS.register("not-a-projector", object)
    with pytest.raises(InvalidParameterError, match="SystemPreset"):
        SYSTEMS.register("bad-system", 42)
    with pytest.raises(InvalidParameterError, match="Lg"):
        SYSTEMS.register("bad-values", ("negative grid", {"Lg": -1.0}))
    assert "bad-values" not in SYSTEMS


def test_fallback_chain_is_composed_not_looked_up():
    nlp = make_projector("nlp")
    assert nlp.fallback is not None and nlp.fallback.name == "bisection"
    assert make_projector("bisection").fallback is None
    assert make_projector("nlp", fallback=None).fallback is None
    # the composed fallback shares the region, limits and tau
    assert nlp.fallback.region is nlp.region and nlp.fallback.tau == nlp.tau


def test_a_runtime_registration_reaches_the_cli_choices():
    class Shy(Projector):
        name = "shy-test"
        fallback_method = None

        def _project(self, i_u, b):  # pragma: no cover - not run
            raise NotImplementedError

    register_projector(Shy)
    try:
        args = build_parser().parse_args(["project", "--method", "shy-test", "--vd", "150",
                                          "--id", "0", "--iq", "0"])
        assert args.method == "shy-test"
    finally:
        PROJECTORS.unregister("shy-test")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["project", "--method", "shy-test"])


def _installed_metadata(site, dist_name: str, entry: str) -> None:
    """The metadata an installed distribution leaves, declaring one projector entry point."""
    dist = site / f"{dist_name.replace('-', '_')}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[cisopt.projectors]\n{entry}\n")


def test_a_broken_plugin_is_reported_not_dropped(tmp_path, monkeypatch):
    _installed_metadata(tmp_path, "broken-plugin", "broken = no_such_module:X")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.raises(PluginError, match="'broken'.*no_such_module"):
            PROJECTORS.reload_plugins()
    finally:
        monkeypatch.undo()
        PROJECTORS.reload_plugins()
    assert "broken" not in PROJECTORS


# ------------------------------------------------------------------ plug-ins
def test_plugin_projector_is_registered_and_conforms(plugin_site):
    assert "radial" in PROJECTORS and "radial" in PROJECTORS.plugins
    proj = make_projector("radial")
    res = proj.project_currents([(171.5, 18.0, -8.7)])
    assert Status(res.status[0]) is Status.PROJECTED
    assert eigen_stability(res.op).stable[0]  # the learned region holds at this point
    check_projector(proj, n=30, seed=3, max_factor=50.0, median_factor=50.0)


def test_plugin_label_method_and_system(plugin_site):
    weak = system_params("weak-grid")
    assert weak.Lg == 0.025
    res = label([(171.5, 13.1, -6.3)], "eigen-margin-1", weak)
    truth = eigen_stability([(171.5, 13.1, -6.3)], weak)
    assert res.margin[0] == pytest.approx(truth.margin[0] - 1.0)
    assert bool(res.stable[0]) == bool(truth.margin[0] >= 1.0)


def test_plugin_controller_runs_in_the_benchmark(plugin_site):
    res = compare(CompareConfig(controllers=("no-ess", "half-droop-radial"), episodes=1,
                                episode_steps=8, backend="serial", figures=False))
    rows = [r for r in res.rows if r["controller"] == "half-droop-radial"]
    assert len(rows) == 8 and all(r["truly_stable"] for r in rows)
    assert res.summary_row("half-droop-radial")["filter"] == "radial"


def test_plugins_reach_every_cli_verb(plugin_site, tmp_path):
    help_text = _cli(plugin_site, "project", "--help", tmp=tmp_path).stdout
    assert "radial" in help_text
    out = _cli(plugin_site, "project", "--method", "radial", "--vd", "171.5", "--id", "18",
               "--iq=-8.7", tmp=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("radial: (18, -8.7) A ->") and "projected" in out.stdout
    bench = _cli(plugin_site, "bench", "projection", "--no-c", "--methods", "radial", "bisection",
                 "--n", "30", "--oracle-n", "1", tmp=tmp_path)
    assert bench.returncode == 0, bench.stderr
    assert "| radial |" in bench.stdout
    comp = _cli(plugin_site, "compare", "--controllers", "half-droop-radial", "--quick",
                "--no-figures", "--backend", "serial", "--output", "out", tmp=tmp_path)
    assert comp.returncode == 0, comp.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["summary"]
    assert [s["controller"] for s in summary] == ["half-droop-radial"]
    lab = _cli(plugin_site, "label", "--method", "eigen-margin-1", "--system", "weak-grid",
               "--vd", "171.5", "--id", "13.1", "--iq=-6.3", "--json", tmp=tmp_path)
    assert lab.returncode == 0, lab.stderr
    margin = float(json.loads(lab.stdout)["margin"])
    truth = eigen_stability([(171.5, 13.1, -6.3)], system_params("weak-grid")).margin[0]
    assert margin == pytest.approx(truth - 1.0, rel=1e-5)
    assert np.isfinite(margin)


def test_a_builtin_cannot_be_shadowed(tmp_path, monkeypatch):
    from cisopt.projection import BisectionProjector

    class Impostor(BisectionProjector):
        name = "bisection"

    with pytest.raises(InvalidParameterError, match="built-in projector"):
        register_projector(Impostor)
    assert PROJECTORS["bisection"] is BisectionProjector
    _installed_metadata(tmp_path, "impostor", "bisection = os:path")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.raises(PluginError, match="would shadow cisopt's built-in"):
            PROJECTORS.reload_plugins()
    finally:
        monkeypatch.undo()
        PROJECTORS.reload_plugins()
    assert PROJECTORS["bisection"] is BisectionProjector


def test_the_cli_reports_a_broken_plugin(tmp_path):
    _installed_metadata(tmp_path, "broken-cli-plugin", "broken = no_such_module:X")
    out = _cli(tmp_path, "label", "--vd", "150", "--id", "0", "--iq", "0", tmp=tmp_path)
    assert out.returncode == 2
    assert "cisopt: error:" in out.stderr and "no_such_module" in out.stderr
    assert "Traceback" not in out.stderr
