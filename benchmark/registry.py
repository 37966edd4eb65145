"""Entry-point discovery of predictors (DESIGN §4).

Every predictor, built-in or third-party, is an entry point in the group
``pedbench.predictors``; its name is the predictor name on the command line and its value
points at a factory (usually a class) that the harness calls as ``factory(**config)``.

Discovery reads only package metadata: no plugin module is imported until that predictor is
requested (:func:`create`) or listed (:func:`listing`, which imports and creates them in a
child process: :mod:`benchmark.plugin_probe`). A plugin that fails to import or to construct,
SystemExit included, is reported with its distribution and its error, and never hides the
others. A
name declared by two distributions is an error naming both; nothing is silently
overwritten. A predictor name becomes part of checkpoint and record paths, so a plugin whose
name cannot be a file name (:func:`benchmark.paths.check_name`: ``../x``, ``my model``) is
listed as broken and refused by :func:`resolve` before it is imported, trained or written.

Setting ``PEDBENCH_DISABLE_PLUGIN_AUTOLOAD`` (to anything but ``0``, ``false``, ``no``,
``off`` or empty) restricts discovery to pedbench's own predictors, for reproducible runs in
an environment with other plugins installed; ``builtin_only=True`` does the same per call.
"""

from __future__ import annotations

import difflib
import json
import os
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from benchmark import paths
from benchmark.errors import RegistryError
from benchmark.protocol import INPUT_NAMES, Predictor

ENTRY_POINT_GROUP = "pedbench.predictors"
DISABLE_ENV = "PEDBENCH_DISABLE_PLUGIN_AUTOLOAD"
#: The distribution whose predictors count as built in.
BUILTIN_DISTRIBUTION = "pedbench"
#: Values of DISABLE_ENV that leave plugin autoloading on.
_FALSE_VALUES = frozenset({"", "0", "false", "no", "off"})
_TRAINING_METHODS = ("fit", "save", "load")


@dataclass(frozen=True)
class PluginInfo:
    """A registered predictor as its package metadata declares it (nothing imported).

    Attributes:
        name: the predictor name (the entry point's name).
        value: the entry point's target, ``"module:attribute"``.
        distribution: the name of the installed distribution that declares it.
        version: that distribution's version.
    """

    name: str
    value: str
    distribution: str
    version: str

    @property
    def builtin(self) -> bool:
        return _normalise(self.distribution) == BUILTIN_DISTRIBUTION

    def describe(self) -> str:
        """``'cv' (pedbench 0.1.0)``: how error messages name a plugin."""
        return f"{self.name!r} ({self.distribution} {self.version})"


@dataclass(frozen=True)
class PredictorListing:
    """A registered predictor after trying to import and create it with its defaults.

    ``inputs``, ``trains`` and ``requires`` (the names of the predictors it builds on) are
    None exactly when ``error`` is set; ``error`` is one line (exception type and message,
    or why the name is ambiguous) and ``detail`` the same as one sentence that names the
    plugin and its distribution.
    """

    plugin: PluginInfo
    inputs: frozenset[str] | None
    trains: bool | None
    error: str | None
    requires: tuple[str, ...] | None = None
    detail: str | None = None


def _entry_points() -> Sequence[metadata.EntryPoint]:
    """The installed entry points of the group: the single discovery path (tests replace it
    with fake entry points)."""
    return tuple(metadata.entry_points(group=ENTRY_POINT_GROUP))


def _normalise(distribution: str) -> str:
    """Distribution names compare like pip compares them (PEP 503)."""
    return distribution.lower().replace("_", "-").replace(".", "-")


def _builtin_only(builtin_only: bool | None) -> bool:
    if builtin_only is not None:
        return builtin_only
    return os.environ.get(DISABLE_ENV, "").strip().lower() not in _FALSE_VALUES


def _info(ep: metadata.EntryPoint) -> PluginInfo:
    dist = getattr(ep, "dist", None)
    # An entry point built by hand has no distribution; say so rather than guess.
    name = getattr(dist, "name", None) or "<unknown distribution>"
    version = getattr(dist, "version", None) or "<unknown version>"
    return PluginInfo(name=ep.name, value=ep.value, distribution=name, version=version)


def _all_plugins() -> dict[str, list[PluginInfo]]:
    found: dict[str, list[PluginInfo]] = {}
    for ep in _entry_points():
        info = _info(ep)
        providers = found.setdefault(info.name, [])
        if info not in providers:  # one distribution seen twice on sys.path is not a clash
            providers.append(info)
    return found


def plugins(*, builtin_only: bool | None = None) -> dict[str, list[PluginInfo]]:
    """Every registered predictor name and its providers (more than one: a duplicate), sorted
    by name. Imports nothing. ``builtin_only=None`` reads ``$PEDBENCH_DISABLE_PLUGIN_AUTOLOAD``.
    """
    only = _builtin_only(builtin_only)
    result = {}
    for name, providers in sorted(_all_plugins().items()):
        kept = [p for p in providers if p.builtin or not only]
        if kept:
            result[name] = kept
    return result


def names(*, builtin_only: bool | None = None) -> list[str]:
    """Sorted names of the registered predictors (duplicates included once)."""
    return list(plugins(builtin_only=builtin_only))


def resolve(name: str, *, builtin_only: bool | None = None) -> PluginInfo:
    """The one plugin providing ``name``; RegistryError if it is unknown, declared twice or
    not usable as a file name."""
    found = plugins(builtin_only=builtin_only)
    if name not in found:
        raise RegistryError(_unknown_message(name, found, builtin_only))
    providers = found[name]
    if len(providers) > 1:
        raise RegistryError(_duplicate_message(name, providers))
    _check_plugin_name(providers[0])
    return providers[0]


def _check_plugin_name(info: PluginInfo) -> None:
    paths.check_name(
        info.name, f"predictor name {info.name!r} from distribution "
        f"'{info.distribution} {info.version}'", error=RegistryError,
        fix=f"ask the authors of {info.distribution} to rename that entry point, or uninstall it")


def _unknown_message(
    name: str, found: Mapping[str, list[PluginInfo]], builtin_only: bool | None
) -> str:
    hidden = [p for p in _all_plugins().get(name, []) if not p.builtin]
    if hidden and _builtin_only(builtin_only):
        provider = hidden[0]
        return (
            f"predictor {provider.describe()} is not built in and third-party plugins are "
            f"disabled; unset {DISABLE_ENV} or drop --builtin-only to use it"
        )
    if not found:
        return (
            f"unknown predictor {name!r}: no predictors are registered in the entry-point "
            f"group {ENTRY_POINT_GROUP!r}; install pedbench (pip install -e .) first"
        )
    close = difflib.get_close_matches(name, list(found), n=1, cutoff=0.5)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"unknown predictor {name!r}; {hint}available: {', '.join(found)}"


def _duplicate_message(name: str, providers: Sequence[PluginInfo]) -> str:
    who = " and ".join(f"{p.distribution} {p.version} ({p.value})" for p in providers)
    fix = "uninstall one of them"
    if any(p.builtin for p in providers):
        fix += " or pass --builtin-only"
    return f"predictor name {name!r} is declared by {len(providers)} distributions: {who}; {fix}"


def one_line(exc: BaseException) -> str:
    """``RuntimeError: no GPU found``: an exception's type and message on one line."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _load_factory(info: PluginInfo) -> Any:
    """The entry point's target, imported from ``info`` alone (so a child process that
    did not discover the plugin itself imports the same one)."""
    ep = metadata.EntryPoint(name=info.name, value=info.value, group=ENTRY_POINT_GROUP)
    try:
        return ep.load()
    except (Exception, SystemExit) as exc:  # any import-time failure belongs to the plugin
        raise RegistryError(
            f"predictor {info.describe()} failed to import {info.value}: {one_line(exc)}"
        ) from exc


def _check_predictor(obj: object, info: PluginInfo) -> None:
    inputs = getattr(obj, "inputs", None)
    if not callable(getattr(obj, "predict", None)) or inputs is None:
        problem = "has no predict method" if inputs is not None else "has no inputs attribute"
        raise RegistryError(
            f"predictor {info.describe()} is not a Predictor: {info.value} created a "
            f"{type(obj).__name__} that {problem} (see benchmark.protocol.Predictor)"
        )
    if not isinstance(inputs, AbstractSet) or not inputs <= INPUT_NAMES or not inputs:
        raise RegistryError(
            f"predictor {info.describe()} declares inputs {inputs!r}; expected a non-empty "
            f"frozenset drawn from {sorted(INPUT_NAMES)}"
        )
    present = [m for m in _TRAINING_METHODS if callable(getattr(obj, m, None))]
    if present and len(present) != len(_TRAINING_METHODS):
        missing = [m for m in _TRAINING_METHODS if m not in present]
        # Otherwise the harness would treat it as untrained and never call fit.
        raise RegistryError(
            f"predictor {info.describe()} defines {', '.join(present)} but not "
            f"{', '.join(missing)}; a trainable predictor needs fit, save and load"
        )


def instantiate(info: PluginInfo, config: Mapping[str, Any]) -> Predictor:
    """Import ``info``'s plugin and create it as ``factory(**config)``, in this process;
    RegistryError when that fails (SystemExit included) or makes no Predictor. A
    KeyboardInterrupt is left to the caller, which alone can tell it from Ctrl-C."""
    factory = _load_factory(info)
    try:
        predictor = factory(**config)
    except (Exception, SystemExit) as exc:  # a plugin's constructor may raise anything
        raise RegistryError(
            f"predictor {info.describe()} could not be created with config "
            f"{dict(config)!r}: {one_line(exc)}"
        ) from exc
    _check_predictor(predictor, info)
    return predictor


def create(
    name: str,
    config: Mapping[str, Any] | None = None,
    *,
    builtin_only: bool | None = None,
) -> tuple[PluginInfo, Predictor]:
    """Import only the plugin providing ``name`` and create it as ``factory(**config)``.

    Returns the plugin (whose distribution and version the result records) and the
    predictor. Raises RegistryError when the name is unknown or ambiguous, when the plugin
    fails to import or to construct, or when the object is not a Predictor.
    """
    info = resolve(name, builtin_only=builtin_only)
    return info, instantiate(info, config or {})


def default_config(info: PluginInfo) -> dict[str, Any]:
    """The config of ``info``'s predictor created without options (what its checkpoints
    of the default setting were trained with)."""
    return predictor_config(instantiate(info, {}))


def run_order(listings: Sequence[PredictorListing]) -> list[str]:
    """The listed names with every predictor after those it ``requires``, otherwise by name;
    a predictor that failed to load goes last. A cycle of requirements is an error."""
    usable = {row.plugin.name: set(row.requires or ()) for row in listings if row.error is None}
    broken = sorted({row.plugin.name for row in listings if row.error is not None})
    order: list[str] = []
    waiting = dict(sorted(usable.items()))
    while waiting:
        ready = [n for n, needs in waiting.items() if not (needs & waiting.keys())]
        if not ready:
            raise RegistryError("predictors require each other in a cycle: "
                                f"{', '.join(sorted(waiting))}")
        order.append(ready[0])
        del waiting[ready[0]]
    return order + [n for n in broken if n not in order]


def listing(*, builtin_only: bool | None = None) -> list[PredictorListing]:
    """Every registered predictor, imported and created with its defaults in a child
    process (:func:`benchmark.plugin_probe.declare`), sorted by name.

    A plugin that fails is listed with its error, also one that exits or ends the child; a
    duplicated name is listed once per distribution, each with an error naming the others;
    a name that cannot be a file name is listed as broken without being imported.
    """
    from benchmark import plugin_probe

    rows: list[PredictorListing | PluginInfo] = []  # a PluginInfo: to be created
    for name, providers in plugins(builtin_only=builtin_only).items():
        if len(providers) > 1:
            rows.extend(_duplicate_listing(name, providers))
        elif (problem := paths.name_problem(name)) is not None:  # never imported
            rows.append(PredictorListing(providers[0], None, None, "the name cannot be used "
                                         f"as a file name: it {problem}"))
        else:
            rows.append(providers[0])
    todo = [(row, {}) for row in rows if isinstance(row, PluginInfo)]
    created = iter(plugin_probe.declare(todo) if todo else ())
    return [next(created) if isinstance(row, PluginInfo) else row for row in rows]


def _duplicate_listing(name: str, providers: Sequence[PluginInfo]) -> list[PredictorListing]:
    rows = []
    for info in providers:
        others = ", ".join(f"{p.distribution} {p.version}" for p in providers if p != info)
        error = f"duplicate name {name!r}: also declared by {others}"
        rows.append(PredictorListing(info, None, None, error))
    return rows


def format_listing(listings: Sequence[PredictorListing]) -> str:
    """The ``pedbench list`` table: name, distribution, version, inputs, trains, status."""
    from tabulate import tabulate  # only the list command needs it

    rows = []
    for row in listings:
        inputs = "-" if row.inputs is None else ", ".join(_ordered_inputs(row.inputs))
        trains = "-" if row.trains is None else ("yes" if row.trains else "no")
        status = "ok" if row.error is None else f"error: {row.error}"
        p = row.plugin
        rows.append([p.name, p.distribution, p.version, inputs, trains, status])
    headers = ["name", "distribution", "version", "inputs", "trains", "status"]
    return tabulate(rows, headers=headers, tablefmt="simple")


def _ordered_inputs(inputs: frozenset[str]) -> list[str]:
    order = ["positions", "crops", "keypoints"]
    return sorted(inputs, key=lambda n: order.index(n) if n in order else len(order))


def predictor_config(predictor: object) -> dict[str, Any]:
    """The predictor's ``config`` (its full effective configuration, JSON-serialisable) as
    the result records it; ``{}`` when it exposes none."""
    config = getattr(predictor, "config", None)
    if config is None:
        return {}
    name = type(predictor).__name__
    if not isinstance(config, Mapping):
        raise RegistryError(
            f"predictor {name}: config must be a dict of JSON values, got {type(config).__name__}"
        )
    try:
        # A round trip gives the record a plain copy the predictor cannot mutate later.
        return json.loads(json.dumps(dict(config), sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise RegistryError(
            f"predictor {name}: config is not JSON-serialisable ({exc}); use plain numbers, "
            "strings, lists and dicts"
        ) from None
