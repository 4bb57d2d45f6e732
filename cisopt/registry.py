"""One registry pattern for every plug-in family: projectors, controllers, label methods, systems.

A :class:`Registry` maps lowercase names to objects (classes, factories,
specifications) in registration order. It is a read-only
:class:`~collections.abc.Mapping`: ``name in REG``, ``REG[name]``,
``list(REG)`` and ``REG.items()`` work as on a dict, and an unknown name
raises :class:`~cisopt.errors.InvalidParameterError` with a "did you mean".

**Third-party plug-ins** come through Python entry points. A package that
declares, in its ``pyproject.toml``::

    [project.entry-points."cisopt.projectors"]
    my-projector = "my_package.module:MyProjector"

adds ``my-projector`` to :data:`cisopt.projection.PROJECTORS` the first
time the registry is read, so ``cisopt project --method my-projector``,
``cisopt bench projection`` and the benchmark list and use it. The groups:

==========================  ===============================================
group                       object an entry point names
==========================  ===============================================
``cisopt.projectors``       a :class:`~cisopt.projection.Projector` subclass
``cisopt.controllers``      a :class:`~cisopt.baselines.Controller` subclass
                            or a ``cisopt.benchmark.ControllerSpec``
``cisopt.label_methods``    a function ``(ops, model, **options) ->
                            LabelResult`` (validated ``(n, 3)`` points, a
                            ``GridFollowingVSC``)
``cisopt.systems``          a :class:`~cisopt.model.systems.SystemPreset`
``cisopt.scenarios``        a :class:`~cisopt.envs.GridScenario` subclass
                            (how the true grid moves)
``cisopt.grid_beliefs``     a :class:`~cisopt.envs.GridBelief` subclass
                            (what a filter believes about the grid)
==========================  ===============================================

A plug-in that fails to load is not silently dropped: reading the registry
raises :class:`PluginError` naming the entry point and the error. Nor may a
plug-in shadow a built-in: a name the package itself registered
(:meth:`Registry.seal_builtins`) cannot be replaced, by an entry point or at
run time.

This module sits below every layer (it imports only :mod:`cisopt.errors`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from importlib.metadata import entry_points
from typing import Any, Generic, TypeVar

from cisopt.errors import CisoptError, InvalidParameterError, did_you_mean

__all__ = ["Registry", "PluginError"]

T = TypeVar("T")


class PluginError(CisoptError, ImportError):
    """An entry-point plug-in could not be loaded or is not of the expected kind."""


class Registry(Mapping[str, T], Generic[T]):
    """Names to plug-ins of one family, built-ins first, then entry-point plug-ins.

    Args:
        kind: What the registry holds, for messages ("projector").
        group: Entry-point group of third-party plug-ins (``None``: none).
        adapt: Called on every registered object, ``adapt(name, obj) -> obj``:
            checks the kind (raise ``TypeError`` to refuse) and may wrap it.
        derive: ``derive(name) -> obj | None``: an object for a name that is
            not registered but composed of registered ones (the benchmark's
            ``agent@filter``); it raises ``InvalidParameterError`` for a
            malformed composite and returns None for a plain unknown name.
            Derived names are not listed.

    Example:
        >>> reg = Registry("colour")
        >>> _ = reg.register("red", 1)
        >>> reg["red"], list(reg)
        (1, ['red'])
        >>> reg["rde"]
        Traceback (most recent call last):
        ...
        cisopt.errors.InvalidParameterError: unknown colour 'rde'; did you mean 'red'? ...
    """

    def __init__(self, kind: str, group: str | None = None, *,
                 adapt: Callable[[str, Any], T] | None = None,
                 derive: Callable[[str], T | None] | None = None) -> None:
        self.kind = kind
        self._derive = derive
        self.group = group
        self._adapt = adapt
        self._items: dict[str, T] = {}
        self._plugins_loaded = group is None
        self._plugin_names: set[str] = set()
        self._builtins: tuple[str, ...] = ()

    # ------------------------------------------------------------ writing
    def register(self, name: str | None = None, obj: Any = None, *,
                 replace: bool = False) -> Any:
        """Register ``obj`` under ``name``; without ``obj`` return a decorator.

        ``name`` defaults to ``obj.name``. A name already taken raises unless
        ``replace=True``.
        """
        if obj is None:
            def deco(o: Any) -> Any:
                self.register(name, o, replace=replace)
                return o

            return deco
        key = (name if name is not None else getattr(obj, "name", None))
        if not isinstance(key, str) or not key:
            raise InvalidParameterError(f"a {self.kind} needs a non-empty string name; got {key!r}")
        key = key.lower()
        if key in self._builtins:
            raise InvalidParameterError(
                f"{key!r} is a built-in {self.kind} of cisopt and cannot be replaced; register "
                "yours under another name")
        if key in self._items and not replace:
            raise InvalidParameterError(
                f"a {self.kind} named {key!r} is already registered; pass replace=True to "
                "override it")
        if self._adapt is not None:
            try:
                obj = self._adapt(key, obj)
            except TypeError as exc:
                raise InvalidParameterError(f"cannot register {self.kind} {key!r}: {exc}") from None
        self._items[key] = obj
        return obj

    def unregister(self, name: str) -> None:
        """Remove ``name`` (tests and notebooks that register temporary plug-ins)."""
        self._items.pop(name.lower(), None)

    def seal_builtins(self) -> None:
        """Mark every name registered so far as a built-in: it cannot be replaced."""
        self._builtins = tuple(self._items)

    @property
    def builtins(self) -> tuple[str, ...]:
        """The built-in names, in order (what a run without a choice uses)."""
        return self._builtins

    # ------------------------------------------------------------ plug-ins
    def load_plugins(self) -> None:
        """Import this group's entry points once (called on first read)."""
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for ep in entry_points(group=self.group):
            if ep.name.lower() in self._builtins:
                raise PluginError(
                    f"{self.kind} plug-in {ep.name!r} ({ep.value}, entry-point group "
                    f"{self.group!r}) would shadow cisopt's built-in {self.kind} of that name; "
                    "the plug-in must use another name")
            try:
                obj = ep.load()
            except Exception as exc:  # any import-time failure of a third-party package
                raise PluginError(
                    f"{self.kind} plug-in {ep.name!r} ({ep.value}, entry-point group "
                    f"{self.group!r}) failed to load: {type(exc).__name__}: {exc}") from exc
            try:
                self.register(ep.name, obj, replace=True)
            except InvalidParameterError as exc:
                raise PluginError(f"{self.kind} plug-in {ep.name!r} ({ep.value}): {exc}") from None
            self._plugin_names.add(ep.name.lower())

    def reload_plugins(self) -> None:
        """Forget the loaded plug-ins and read the entry points again."""
        for name in self._plugin_names:
            self._items.pop(name, None)
        self._plugin_names.clear()
        self._plugins_loaded = self.group is None
        self.load_plugins()

    @property
    def plugins(self) -> tuple[str, ...]:
        """Names that came from entry points."""
        self.load_plugins()
        return tuple(n for n in self._items if n in self._plugin_names)

    # ------------------------------------------------------------ reading
    def get_or_raise(self, name: str, field: str | None = None) -> T:
        """The object of ``name``; an unknown name raises with a "did you mean"."""
        self.load_plugins()
        key = str(name).lower()
        if key not in self._items and self._derive is not None:
            try:
                obj = self._derive(key)
            except InvalidParameterError as exc:
                raise InvalidParameterError(f"{field}: {exc}" if field else str(exc)) from None
            if obj is not None:
                return obj
        if key not in self._items:
            what = f"{field}: " if field else ""
            raise InvalidParameterError(
                f"{what}unknown {self.kind} {name!r}{did_you_mean(key, self._items)}; "
                f"choose one of {', '.join(self._items)}")
        return self._items[key]

    def __getitem__(self, name: str) -> T:
        return self.get_or_raise(name)

    def __contains__(self, name: object) -> bool:
        self.load_plugins()
        if not isinstance(name, str):
            return False
        if name.lower() in self._items:
            return True
        if self._derive is None:
            return False
        try:
            return self._derive(name.lower()) is not None
        except InvalidParameterError:
            return False

    def __iter__(self) -> Iterator[str]:
        self.load_plugins()
        return iter(list(self._items))

    def __len__(self) -> int:
        self.load_plugins()
        return len(self._items)

    def names(self) -> tuple[str, ...]:
        """Every name, built-ins in their order, then plug-ins."""
        return tuple(self)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self)})"
