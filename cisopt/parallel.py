"""Execution backends for independent cells: serial, joblib (local processes), Ray (cluster).

:func:`map_cells` applies a top-level function to a list of argument tuples
and returns the results **in input order** whatever the backend, so that a
run is the same row for row on one core, on a laptop's cores or on a Ray
cluster. Ray is an optional extra (``pip install "cisopt[ray]"``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from cisopt.errors import InvalidParameterError, did_you_mean

__all__ = ["BACKENDS", "map_cells", "check_backend", "init_ray"]

#: Names accepted by ``--backend``.
BACKENDS = ("serial", "joblib", "ray")


def check_backend(backend: str) -> str:
    """Validate a backend name (and that Ray is importable for ``ray``)."""
    if backend not in BACKENDS:
        raise InvalidParameterError(
            f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}"
            + did_you_mean(backend, BACKENDS))
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise InvalidParameterError(
                "backend 'ray' needs Ray: pip install \"cisopt[ray]\"") from exc
    return backend


def init_ray(address: str | None = None, **kwargs: Any) -> None:
    """``ray.init`` from a neutral working directory.

    Ray puts the driver's working directory first on its workers'
    ``sys.path``. Started from a cisopt source checkout, the workers would
    then import the checkout's ``cisopt/`` - which lacks ``cisopt.envs`` and
    ``cisopt.baselines``, mapped in only at installation - instead of the
    installed package. Initializing from a temporary directory avoids that;
    call this (or ``ray.init`` outside a checkout) when you start Ray yourself.
    """
    import os
    import tempfile

    import ray

    cwd = os.getcwd()
    # an empty directory that outlives the call: the workers keep it as their cwd
    os.chdir(tempfile.mkdtemp(prefix="cisopt-ray-"))
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 ignore_reinit_error=True, **kwargs)
    finally:
        os.chdir(cwd)


def map_cells(
    fn: Callable[..., Any],
    cells: Sequence[tuple[Any, ...]],
    *,
    backend: str = "serial",
    address: str | None = None,
    n_jobs: int = -1,
    progress: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """``[fn(*cell) for cell in cells]`` on the chosen backend, in input order.

    Args:
        fn: A picklable (module-level) function.
        cells: Argument tuples.
        backend: ``serial``, ``joblib`` (``n_jobs`` local processes) or
            ``ray`` (tasks on the cluster at ``address``; a local instance
            when ``address`` is None and none is running).
        address: Ray cluster address (``ray.init(address=...)``).
        n_jobs: joblib worker count (-1: all cores).
        progress: Called as ``progress(done, total)``.
    """
    check_backend(backend)
    total = len(cells)
    if backend == "serial":
        out = []
        for k, cell in enumerate(cells):
            out.append(fn(*cell))
            if progress is not None:
                progress(k + 1, total)
        return out
    if backend == "joblib":
        from joblib import Parallel, delayed

        par = Parallel(n_jobs=n_jobs, return_as="generator")
        out = []
        for k, res in enumerate(par(delayed(fn)(*cell) for cell in cells)):
            out.append(res)
            if progress is not None:
                progress(k + 1, total)
        return out
    import ray

    if not ray.is_initialized():
        init_ray(address)
    remote = ray.remote(fn)
    refs = [remote.remote(*cell) for cell in cells]
    index = {ref: k for k, ref in enumerate(refs)}
    out: list[Any] = [None] * total
    pending, done = list(refs), 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            out[index[ref]] = ray.get(ref)
            done += 1
            if progress is not None:
                progress(done, total)
    return out
