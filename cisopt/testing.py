"""Public test helpers: modelling-option sets and Hypothesis strategies.

Users checking their own extensions can reuse these; Hypothesis is imported
only when a strategy is requested (``pip install cisopt[test]``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["MODEL_OPTION_SETS", "operating_points"]

#: Combinations of modelling options every model check should run over.
MODEL_OPTION_SETS: list[dict[str, Any]] = [
    {},
    {"pade_order": 1},
    {"pade_order": 0},
    {"pade_order": 3, "feedforward": "filtered", "ff_cutoff_hz": 300.0},
    {"feedforward": "off", "decoupling": False},
    {"pll_input": "normalized", "Rf": 0.1, "Rg": 0.3},
    {"pll_input": "volts"},
]


def operating_points(
    vd: tuple[float, float] = (100.0, 200.0), i: tuple[float, float] = (-20.0, 20.0)
):
    """Hypothesis strategy for one operating point ``(vd, id, iq)`` (V, A, A)."""
    try:
        from hypothesis import strategies as st
    except ImportError as exc:  # pragma: no cover
        from cisopt.errors import CisoptError

        class MissingDependency(CisoptError, ImportError):
            pass

        raise MissingDependency(
            "cisopt.testing strategies need Hypothesis: pip install 'cisopt[test]'"
        ) from exc
    fin = {"allow_nan": False, "allow_infinity": False}
    return st.tuples(st.floats(*vd, **fin), st.floats(*i, **fin), st.floats(*i, **fin))
