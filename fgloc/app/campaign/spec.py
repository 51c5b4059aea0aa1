"""A campaign spec (YAML) and the runs it expands to.

A campaign is scenarios x seeds x durations x methods. The spec names them; :func:`expand` turns
it into :class:`RunSpec` records, each with a stable :attr:`RunSpec.run_id` (a hash of what the
run computes), so that a rerun of the same spec, or of a spec that adds seeds, finds the runs
already done. The minimal spec::

    scenarios: [flight1, flight2]        # built-in names, YAML paths, or {name:, base:, ...overrides}
    seeds: [1, 2, 3]                     # or {start: 1, count: 10}
    duration: 60                         # s, optional (whole flight when absent); or a list
    methods: [ukf, fixed-lag, batch]     # or {method: fixed-lag, name: fixed-lag-5s, lag: 5.0}

Optional keys: ``bound: true`` adds one Cramer-Rao bound run per flight (the efficiency
RMSE/sqrt(CRB) of the summary needs it), ``name``, and ``options`` (estimator options applied to
every method of that family: ``{filter: {...}, smoother: {...}}``).
"""

from __future__ import annotations

import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from fgloc.base.errors import FglocError
from fgloc.estimation.smoothing.options import SmootherMethod, SmootherOptions, VisionFactor
from fgloc.estimation.ukf.options import FilterMethod, FilterOptions
from fgloc.sim.scenarios import BUILTIN, Scenario, load_scenario, scenario_from_dict

SPEC_FILE = "campaign.yaml"
SPEC_KEYS = ("name", "scenarios", "seeds", "duration", "methods", "bound", "options")


class CampaignSpecError(FglocError, ValueError):
    """A campaign spec that cannot be run: the message names the file and the key."""

    def __init__(self, message: str, file: str | None = None, key: str | None = None):
        where = ", ".join(part for part in (file, f"key {key!r}" if key else None) if part)
        super().__init__(f"{where}: {message}" if where else message)
        self.file, self.key = file, key


class Estimator(str, Enum):
    """What a campaign method runs: one of the estimation layer's methods, the batch with the
    direct conic factor, or the Cramer-Rao bound of the batch graph (not an estimator: the
    reference of the efficiency)."""

    UKF = FilterMethod.UKF.value
    UKF_BIAS = FilterMethod.UKF_BIAS.value
    UKF_VECTOR = FilterMethod.UKF_VECTOR.value
    FIXED_LAG = SmootherMethod.FIXED_LAG.value
    BATCH = SmootherMethod.BATCH.value
    BATCH_CONIC = "batch-conic"
    ISAM2 = SmootherMethod.ISAM2.value
    BOUND = "bound"

    @property
    def is_filter(self) -> bool:
        return self.value in {m.value for m in FilterMethod}

    @property
    def measurement(self) -> VisionFactor:
        return VisionFactor.CONIC if self is Estimator.BATCH_CONIC else VisionFactor.POSITION

    @property
    def smoother_method(self) -> SmootherMethod:
        return SmootherMethod.BATCH if self in (Estimator.BATCH_CONIC, Estimator.BOUND) else SmootherMethod(self.value)


@dataclass(frozen=True)
class ScenarioRef:
    """A scenario as the spec gives it: ``label`` (the table's ``scenario`` column) and its
    ``definition`` (a built-in name, a YAML path, or a mapping of overrides), kept so that the run
    id changes when the scenario does."""

    label: str
    definition: str | dict

    def load(self) -> Scenario:
        if isinstance(self.definition, dict):
            return scenario_from_dict(dict(self.definition), default_name=self.label)
        return load_scenario(self.definition)

    def fingerprint(self) -> Any:
        """What identifies the scenario's content: a YAML file's text, not its path."""
        if isinstance(self.definition, str) and self.definition not in BUILTIN:
            return {"file_text": Path(self.definition).read_text()}
        return self.definition


@dataclass(frozen=True)
class MethodSpec:
    """One method of the campaign: ``name`` (the table's ``method`` column), the estimator and the
    option overrides (field names of :class:`FilterOptions` or :class:`SmootherOptions`)."""

    name: str
    estimator: Estimator
    options: dict = field(default_factory=dict)

    def filter_options(self) -> FilterOptions:
        return _apply(FilterOptions(), self.options, self.name)

    def smoother_options(self) -> SmootherOptions:
        options = _apply(SmootherOptions(), self.options, self.name)
        return _apply(options, {"measurement": self.estimator.measurement}, self.name)


@dataclass(frozen=True)
class FlightKey:
    """One simulated flight: scenario, seed and duration (s; None: the scenario's own)."""

    scenario: ScenarioRef
    seed: int
    duration: float | None

    @property
    def flight_id(self) -> str:
        return _digest({"scenario": self.scenario.fingerprint(), "seed": self.seed, "duration": self.duration})


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a method on a flight."""

    flight: FlightKey
    method: MethodSpec

    @property
    def run_id(self) -> str:
        return _digest({"flight": self.flight.flight_id, "estimator": self.method.estimator.value,
                        "options": self.method.options})

    def labels(self) -> dict:
        """The columns that say which run a table row is."""
        return {"run_id": self.run_id, "flight_id": self.flight.flight_id, "scenario": self.flight.scenario.label,
                "seed": self.flight.seed, "duration": self.flight.duration, "method": self.method.name}


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    scenarios: tuple[ScenarioRef, ...]
    seeds: tuple[int, ...]
    durations: tuple[float | None, ...]
    methods: tuple[MethodSpec, ...]
    bound: bool = False

    def runs(self) -> list[RunSpec]:
        """Every run, flight by flight (the runs of one flight are neighbours: a worker that has just
        simulated a flight is likely to get its next method)."""
        methods = list(self.methods)
        if self.bound:
            methods.append(MethodSpec(Estimator.BOUND.value, Estimator.BOUND))
        return [RunSpec(FlightKey(scenario, seed, duration), method)
                for scenario in self.scenarios for duration in self.durations for seed in self.seeds for method in methods]


def _digest(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=_jsonable)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _jsonable(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    raise TypeError(f"not JSON: {value!r}")


def _convert(value: Any, kind: Any, where: str) -> Any:
    """A YAML scalar as an options field's type (float, int, bool, enums, optional of these)."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if value is None:
            return None
        if len(args) == 1:
            return _convert(value, args[0], where)
    if isinstance(kind, type) and issubclass(kind, Enum):
        try:
            return kind(value)
        except ValueError:
            raise CampaignSpecError(f"{value!r} is not one of {[m.value for m in kind]}", key=where) from None
    if kind is bool and isinstance(value, bool):
        return value
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if origin is tuple and isinstance(value, (list, tuple)):
        return tuple(float(v) for v in value)
    raise CampaignSpecError(f"cannot use {value!r} as {getattr(kind, '__name__', kind)}", key=where)


def _apply(options: Any, overrides: dict, where: str) -> Any:
    """``options`` with ``overrides`` (flat field names, or nested mappings for nested option records)."""
    hints = typing.get_type_hints(type(options))
    names = {f.name for f in fields(options)}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}"
        if key not in names:
            raise CampaignSpecError(f"unknown option (known: {', '.join(sorted(names))})", key=path)
        current = getattr(options, key)
        if is_dataclass(current) and isinstance(value, dict):
            changes[key] = _apply(current, value, path)
        elif isinstance(value, Enum):
            changes[key] = value
        else:
            changes[key] = _convert(value, hints[key], path)
    return replace(options, **changes)


def _scenarios(value: Any, base: Path) -> tuple[ScenarioRef, ...]:
    if not isinstance(value, list) or not value:
        raise CampaignSpecError("must be a non-empty list of scenario names, YAML paths or mappings", key="scenarios")
    refs = []
    for k, item in enumerate(value):
        if isinstance(item, str):
            if item in BUILTIN:
                refs.append(ScenarioRef(item, item))
                continue
            path = Path(item) if Path(item).is_absolute() else base / item
            if not path.is_file():
                raise CampaignSpecError(f"{item!r} is neither a built-in ({', '.join(sorted(BUILTIN))}) nor a file", key=f"scenarios[{k}]")
            refs.append(ScenarioRef(path.stem, str(path)))
        elif isinstance(item, dict):
            definition = dict(item)
            label = definition.get("name")
            if not isinstance(label, str) or not label:
                raise CampaignSpecError("a scenario mapping needs a 'name'", key=f"scenarios[{k}]")
            refs.append(ScenarioRef(label, definition))
        else:
            raise CampaignSpecError(f"cannot use {item!r} as a scenario", key=f"scenarios[{k}]")
    labels = [r.label for r in refs]
    if len(set(labels)) != len(labels):
        raise CampaignSpecError(f"scenario names must be unique, got {labels}", key="scenarios")
    for k, ref in enumerate(refs):
        try:
            ref.load()
        except FglocError as error:
            raise CampaignSpecError(str(error), key=f"scenarios[{k}]") from error
    return tuple(refs)


def _seeds(value: Any) -> tuple[int, ...]:
    if isinstance(value, dict):
        if set(value) != {"start", "count"} or not all(isinstance(value[k], int) and not isinstance(value[k], bool) for k in value):
            raise CampaignSpecError("a seed range is {start: <int>, count: <int>}", key="seeds")
        if value["count"] < 1:
            raise CampaignSpecError("count must be at least 1", key="seeds.count")
        return tuple(range(value["start"], value["start"] + value["count"]))
    if isinstance(value, int) and not isinstance(value, bool):
        return (value,)
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        if len(set(value)) != len(value):
            raise CampaignSpecError(f"seeds repeat: {value}", key="seeds")
        return tuple(value)
    raise CampaignSpecError(f"must be a list of integers or {{start, count}}, got {value!r}", key="seeds")


def _durations(value: Any) -> tuple[float | None, ...]:
    values = value if isinstance(value, list) else [value]
    out = []
    for item in values:
        if item is None:
            out.append(None)
        elif isinstance(item, (int, float)) and not isinstance(item, bool) and math.isfinite(item) and item > 0.5:
            out.append(float(item))
        else:
            raise CampaignSpecError(f"a duration is a number of seconds above 0.5, got {item!r}", key="duration")
    return tuple(out)


def _methods(value: Any, options: dict) -> tuple[MethodSpec, ...]:
    if not isinstance(value, list) or not value:
        raise CampaignSpecError("must be a non-empty list of methods", key="methods")
    known = [e.value for e in Estimator if e is not Estimator.BOUND]
    methods = []
    for k, item in enumerate(value):
        where = f"methods[{k}]"
        entry = {"method": item} if isinstance(item, str) else dict(item) if isinstance(item, dict) else None
        if entry is None or "method" not in entry:
            raise CampaignSpecError(f"a method is a name or {{method: <name>, ...options}}, got {item!r}", key=where)
        name = entry.pop("method")
        if name not in known:
            raise CampaignSpecError(f"unknown method {name!r} (known: {', '.join(known)})", key=where)
        estimator = Estimator(name)
        label = entry.pop("name", name)
        family = "filter" if estimator.is_filter else "smoother"
        merged = {**options.get(family, {}), **entry}
        method = MethodSpec(str(label), estimator, merged)
        method.filter_options() if estimator.is_filter else method.smoother_options()  # unknown keys fail here
        methods.append(method)
    labels = [m.name for m in methods]
    if len(set(labels)) != len(labels):
        raise CampaignSpecError(f"method names must be unique (give a 'name' to a repeated method), got {labels}", key="methods")
    return tuple(methods)


def spec_from_dict(data: Any, file: str | None = None, base: Path | None = None) -> CampaignSpec:
    """A :class:`CampaignSpec` from parsed YAML; relative scenario paths are relative to ``base``."""
    try:
        if not isinstance(data, dict):
            raise CampaignSpecError("a campaign spec is a mapping at the top level")
        unknown = sorted(set(data) - set(SPEC_KEYS))
        if unknown:
            raise CampaignSpecError(f"unknown keys {unknown} (known: {', '.join(SPEC_KEYS)})")
        for key in ("scenarios", "seeds", "methods"):
            if key not in data:
                raise CampaignSpecError("is required", key=key)
        options = data.get("options") or {}
        if not isinstance(options, dict) or set(options) - {"filter", "smoother"}:
            raise CampaignSpecError("options is {filter: {...}, smoother: {...}}", key="options")
        bound = data.get("bound", False)
        if not isinstance(bound, bool):
            raise CampaignSpecError(f"must be true or false, got {bound!r}", key="bound")
        return CampaignSpec(
            name=str(data.get("name") or (Path(file).stem if file else "campaign")),
            scenarios=_scenarios(data["scenarios"], base or Path.cwd()),
            seeds=_seeds(data["seeds"]),
            durations=_durations(data.get("duration")),
            methods=_methods(data["methods"], options),
            bound=bound,
        )
    except CampaignSpecError as error:
        if file and error.file is None:
            raise CampaignSpecError(str(error), file=file) from None
        raise


def load_spec(path: Path | str) -> CampaignSpec:
    """Read a campaign spec file (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise CampaignSpecError("no such file", file=str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise CampaignSpecError(f"not valid YAML ({error})", file=str(path)) from error
    return spec_from_dict(data, file=str(path), base=path.parent)
