"""The controllers of the benchmark: one registry, each entry a :class:`ControllerSpec`.

=====================  =======================================  ============
name                   controller                               filter
=====================  =======================================  ============
``no-ess``             ESS idle (the paper's base case)         -
``droop``              P = -k_p df, as utilities deploy it      -
``droop+bisection``    the same droop                           bisection
``td3-limits``         TD3 trained with the operating limits    limits
                       only (the paper's Case 1)
``td3-lagrangian``     TD3-Lagrangian: limits only, stability   limits
                       learned as a cost (constrained RL), its
                       multiplier by dual ascent
``td3-lagrangian-pid``  the same, its multiplier by a PID       limits
                       update (Stooke et al. 2020)
``safe-td3-<proj>``    Safe-TD3 trained behind ``<proj>``       ``<proj>``
                       (bisection: the paper's Case 2; nlp; qp)
``safe-td3-``          Safe-TD3 behind bisection, trained with  bisection
``lagrangian``         ``td3-lagrangian-pid``'s cost: what the
                       filter had to correct
``td3-limits-fast``,   ``td3-limits`` and ``safe-td3-<proj>``   limits,
``safe-td3-``          trained with the fast recipe             ``<proj>``
``<proj>-fast``        (``--recipe fast``)
``safe-td3-oracle``    the bisection-trained Safe-TD3 behind    oracle
                       the eigenvalue oracle (ground truth)
``droop+safety-layer``  the droop                                safety-layer
``safe-td3-safety-``   the bisection-trained Safe-TD3 behind    safety-layer
``layer``              the one-step linearized safety layer
                       (Dalal et al. 2018)
``mpc``                clairvoyant MPC: the lower bound (given  -
                       the episode's hidden truth)
=====================  =======================================  ============

``<controller>@<filter>`` runs any of them behind another filter (the
crossed comparison, ``cisopt compare --cross``).

Behind the certified region (``cisopt certify``; not in the default list):
``safe-td3-certified`` (the bisection-trained agent behind the ``certified``
projector), ``safe-td3-bisection+gate`` (the same agent behind bisection and
the certified gate, ``bisection+gate``) and ``droop+certified``.

Under an uncertain grid (``cisopt compare --scenario NAME``), the filters
differ in what they know of the grid (``knowledge``,
:data:`cisopt.envs.FILTER_KNOWLEDGE`): ``nominal`` (the shipped region and
grid), ``margin`` (a region with a decay-rate margin), ``robust`` (stable
for every grid of the range), ``adaptive`` (its own grid estimate) and
``informed`` (given the TRUE grid: a yardstick, not a converter's filter).
``droop+<knowledge>`` puts the droop behind each, ``safe-td3-robust`` is
Safe-TD3 trained on ``uncertain-grid`` behind the robust filter (run behind
each knowledge as ``safe-td3-robust+<knowledge>``), ``td3-limits-ug`` TD3
trained on ``uncertain-grid`` with the operating limits only.

A third-party package adds a controller through the entry-point group
``cisopt.controllers`` (:mod:`cisopt.registry`): the entry point names a
:class:`ControllerSpec`, or a :class:`~cisopt.baselines.Controller`
subclass built without arguments (its class attribute ``safety_filter``,
a projector name, sets the filter; none means unfiltered). ``cisopt
compare --controllers NAME`` then runs it. Register controllers in an
importable module or an entry point: the joblib and Ray backends' worker
processes read the registry afresh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cisopt.agents import agents_dir, seed_policies
from cisopt.baselines import AgentController, ClairvoyantMPC, Controller, Droop, NoESS
from cisopt.registry import Registry

__all__ = ["ControllerSpec", "CONTROLLERS", "policy_path", "agent_location", "make_controller"]


@dataclass(frozen=True)
class ControllerSpec:
    """How the benchmark builds a controller and which filter it runs behind.

    Attributes:
        factory: ``factory(cfg, spec) -> Controller``; ``cfg`` is the run's
            :meth:`~cisopt.benchmark.CompareConfig.to_dict`.
        projector: Registered projector of its safety filter (None: unfiltered).
        agent: Name of the trained agent it loads (agent controllers only).
        description: One line for tables and ``--help``.
        knowledge: What its filter knows of the grid
            (:data:`cisopt.envs.FILTER_KNOWLEDGE`; ``informed`` reads the truth).
        recipe: The training recipe of its agent (a key of
            :data:`cisopt.agents.RECIPES`; default ``paper``): its cost of
            safety is measured against the limits-only agent of the same recipe.
        retrains: The controller whose agent this one trains again with
            another recipe, behind the same filter: the benchmark tests the pair.
    """

    factory: Callable[[dict[str, Any], ControllerSpec], Controller]
    projector: str | None = None
    agent: str | None = None
    description: str = ""
    knowledge: str = "nominal"
    recipe: str = "paper"
    retrains: str | None = None

    @property
    def filter_name(self) -> str:
        """``<projector>`` or ``<projector>/<knowledge>`` (``none`` unfiltered), for tables."""
        if not self.projector:
            return "none"
        return self.projector if self.knowledge == "nominal" else \
            f"{self.projector}/{self.knowledge}"


def agent_location(agent: str, agents: dict[str, str], system: str = "paper") -> Path:
    """Where an agent's policies are: its override, else the agent shipped for ``system``.

    An override (``[compare.agents]``) is a policy file or a folder of
    ``seed-<k>/policy.npz``. Without one, and without an agent shipped for
    ``system``, the agent shipped for the paper's system is used.
    """
    if agent in agents:
        return Path(agents[agent])
    own = agents_dir(system) / agent
    return own if seed_policies(own) else agents_dir() / agent


def policy_path(agent: str, agents: dict[str, str], system: str = "paper") -> Path:
    """The policy file of an agent's first training seed (see :func:`agent_location`)."""
    loc = agent_location(agent, agents, system)
    if loc.is_file():
        return loc
    runs = seed_policies(loc)
    return runs[0][1] if runs else (loc if loc.suffix == ".npz" else loc / "policy.npz")


def _no_ess(cfg: dict[str, Any], spec: ControllerSpec) -> Controller:
    return NoESS()


def _droop(cfg: dict[str, Any], spec: ControllerSpec) -> Controller:
    return Droop(k_p=cfg["droop_gain"], k_q=0.0)


def _mpc(cfg: dict[str, Any], spec: ControllerSpec) -> Controller:
    return ClairvoyantMPC(max_iter=cfg["mpc_max_iter"])


def _agent(cfg: dict[str, Any], spec: ControllerSpec) -> Controller:
    assert spec.agent is not None
    return AgentController(policy_path(spec.agent, cfg["agents"], cfg.get("system", "paper")),
                           spec.agent)


def _adapt(name: str, obj: Any) -> ControllerSpec:
    if isinstance(obj, ControllerSpec):
        return obj
    if isinstance(obj, type) and issubclass(obj, Controller):
        doc = (obj.__doc__ or name).strip().splitlines()[0]
        return ControllerSpec(lambda cfg, spec, cls=obj: cls(),
                              getattr(obj, "safety_filter", None), None, doc)
    raise TypeError(f"a controller is a ControllerSpec or a cisopt.baselines.Controller "
                    f"subclass; got {obj!r}")


def _crossed(name: str) -> ControllerSpec | None:
    """``<controller>@<filter>``: a registered controller run behind another filter.

    The crossed comparison (every agent behind every filter) names its
    controllers so; ``<filter>`` is a registered projector or ``none``. The
    controller's grid knowledge is kept (``nominal`` for the agents of the
    nominal scenario).
    """
    if "@" not in name:
        return None
    from cisopt.errors import InvalidParameterError, did_you_mean
    from cisopt.projection import PROJECTORS

    base, _, filt = name.rpartition("@")
    spec = CONTROLLERS.get_or_raise(base, "controllers") if base else None
    if spec is None:
        raise InvalidParameterError(f"unknown controller {name!r}: write <controller>@<filter>")
    if filt != "none" and filt not in PROJECTORS:
        names = list(dict.fromkeys(["none", *PROJECTORS]))
        raise InvalidParameterError(
            f"unknown filter {filt!r} in {name!r}{did_you_mean(filt, names)}; choose one of "
            f"{', '.join(names)}")
    return ControllerSpec(spec.factory, None if filt == "none" else filt, spec.agent,
                          f"{spec.description or base}, run behind {filt}", spec.knowledge)


#: Every controller the benchmark knows, in table order (entry-point group
#: ``cisopt.controllers``); ``<controller>@<filter>`` runs one behind another filter.
CONTROLLERS: Registry[ControllerSpec] = Registry("controller", "cisopt.controllers",
                                                 adapt=_adapt, derive=_crossed)
for _name, _spec in (
    ("no-ess", ControllerSpec(_no_ess, description="ESS idle (paper base case)")),
    ("droop", ControllerSpec(_droop, description="P = -k_p df, no filter")),
    ("droop+bisection", ControllerSpec(_droop, "bisection",
                                       description="the droop behind the bisection filter")),
    ("td3-limits", ControllerSpec(_agent, "limits", "td3-limits",
                                  "TD3, operating limits only (paper Case 1)")),
    ("td3-lagrangian", ControllerSpec(
        _agent, "limits", "td3-lagrangian", "TD3-Lagrangian: operating limits only, leaving "
        "S_tau learned as a cost with a Lagrange multiplier (constrained-RL baseline)")),
    ("td3-lagrangian-pid", ControllerSpec(
        _agent, "limits", "td3-lagrangian-pid", "TD3-Lagrangian with a PID multiplier "
        "(Stooke et al. 2020): operating limits only, S_tau learned as a cost")),
    ("safe-td3-bisection", ControllerSpec(_agent, "bisection", "safe-td3-bisection",
                                          "Safe-TD3 + bisection (paper Case 2)")),
    ("safe-td3-nlp", ControllerSpec(_agent, "nlp", "safe-td3-nlp",
                                    "Safe-TD3 + CasADi/IPOPT NLP")),
    ("safe-td3-qp", ControllerSpec(_agent, "qp", "safe-td3-qp",
                                   "Safe-TD3 + OSQP linearized QP")),
    ("safe-td3-lagrangian", ControllerSpec(
        _agent, "bisection", "safe-td3-lagrangian", "Safe-TD3 + bisection, trained as "
        "TD3-Lagrangian (PID) with the filter's corrections as its cost")),
    # the paper system's agents again with the fast recipe: the same filter, the same name + -fast
    *((f"{base}-fast", ControllerSpec(
        _agent, p, f"{base}-fast", f"{base} trained with the fast recipe (256-256, batch 128, "
        "an update every second step)", recipe="fast", retrains=base))
      for base, p in (("td3-limits", "limits"), ("safe-td3-bisection", "bisection"),
                      ("safe-td3-nlp", "nlp"), ("safe-td3-qp", "qp"))),
    ("safe-td3-oracle", ControllerSpec(_agent, "oracle", "safe-td3-bisection",
                                       "the bisection agent behind the eigenvalue oracle")),
    ("safe-td3-certified", ControllerSpec(_agent, "certified", "safe-td3-bisection",
                                          "the bisection agent behind the certified region")),
    ("safe-td3-bisection+gate", ControllerSpec(
        _agent, "bisection+gate", "safe-td3-bisection",
        "the bisection agent behind bisection + the certified gate")),
    ("droop+certified", ControllerSpec(_droop, "certified",
                                       description="the droop behind the certified region")),
    ("droop+safety-layer", ControllerSpec(
        _droop, "safety-layer", description="the droop behind the one-step linearized safety "
        "layer (Dalal et al. 2018)")),
    ("safe-td3-safety-layer", ControllerSpec(
        _agent, "safety-layer", "safe-td3-bisection",
        "the bisection agent behind the one-step linearized safety layer")),
    ("mpc", ControllerSpec(_mpc, description="clairvoyant MPC (lower bound; given the "
                                            "episode's hidden truth)")),
    *((f"droop+{k}", ControllerSpec(_droop, "bisection", knowledge=k,
                                    description=f"the droop behind the {k} bisection filter"
                                    + (" (given the true grid)" if k == "informed" else "")))
      for k in ("margin", "robust", "adaptive", "informed")),
    ("td3-limits-ug", ControllerSpec(_agent, "limits", "td3-limits-ug",
                                     "TD3 trained on uncertain-grid, operating limits only")),
    ("safe-td3-robust", ControllerSpec(_agent, "bisection", "safe-td3-robust",
                                       "Safe-TD3 trained on uncertain-grid behind the robust "
                                       "filter", knowledge="robust")),
    *((f"safe-td3-robust+{k}", ControllerSpec(
        _agent, "bisection", "safe-td3-robust",
        f"the robust-trained Safe-TD3 behind the {k} filter"
        + (" (given the true grid)" if k == "informed" else ""), knowledge=k))
      for k in ("nominal", "adaptive", "informed")),
):
    CONTROLLERS.register(_name, _spec)
del _name, _spec
CONTROLLERS.seal_builtins()


def make_controller(name: str, cfg: dict[str, Any]) -> Controller:
    """Build the registered controller ``name`` for a run's configuration dict."""
    spec = CONTROLLERS.get_or_raise(name, "controllers")
    ctrl = spec.factory(cfg, spec)
    if not isinstance(ctrl, Controller):
        raise TypeError(f"controller {name!r}: its factory returned {type(ctrl).__name__}, "
                        "not a cisopt.baselines.Controller")
    return ctrl
