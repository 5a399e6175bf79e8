"""The sweep spec: typed classes that validate a spec file, and the validated :class:`SweepSpec`.

A spec file is checked by :class:`SpecFile` (with :class:`GridSpec` and :class:`ExplicitRun`
inside it): unknown keys, wrong kinds of values, empty or repeated grid values, bad seeds,
options the sweep sets itself and unregistered task or backbone names are refused with a
:class:`SweepSpecError` naming the key (``grid.seed``, ``runs[0]``) and, for an unknown key,
the valid ones. :func:`load_spec` turns a valid file into a :class:`SweepSpec`.
"""

from __future__ import annotations

import difflib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Mapping

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError, ValidationInfo, field_validator, model_validator

from lemurs.studies.sweep.errors import SweepSpecError

AXES = ("task", "backbone", "seed")
#: The ``lemurs fit`` option behind each named axis.
AXIS_OPTIONS = {"task": "data.task", "backbone": "model.backbone", "seed": "seed_everything"}
#: Options the sweep sets itself; an override may not set them.
MANAGED_OPTIONS = {
    "data.task": "use grid.task or a run's task",
    "model.backbone": "use grid.backbone or a run's backbone",
    "seed_everything": "use grid.seed or a run's seed",
    "run_root": "the sweep puts every run under SWEEP_DIR/runs",
    "run_name": "the sweep names runs {task}-{backbone}-s{seed}[-{key}{value}...]",
    "ckpt_path": "the sweep resumes interrupted runs with --ckpt_path last itself",
    "config": "list config files under the spec's 'configs' or 'run_config'",
}
_OPTION_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


# --------------------------------------------------------------------------------------
# Field checks (each raises ValueError with the message the spec's author reads)
# --------------------------------------------------------------------------------------


def _safe_name(value: Any) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise ValueError(f"must be a filesystem-safe string (letters, digits, . _ + -), got {value!r}")
    return value


def _values(value: Any) -> list[Any]:
    """A grid axis: a non-empty list without repeated values."""
    if not isinstance(value, list):
        hint = f" (write [{value!r}] for a single value)" if not isinstance(value, (dict, type(None))) else ""
        raise ValueError(f"must be a list of values, got {_kind(value)} {value!r}{hint}")
    if not value:
        raise ValueError("is empty: a grid axis needs at least one value")
    seen: list[Any] = []
    for item in value:
        if item in seen:
            raise ValueError(f"lists {item!r} twice")
        seen.append(item)
    return value


def _seed(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"a seed must be a non-negative integer, got {_kind(value)} {value!r}")
    return value


def _option_key(key: Any) -> str:
    if not isinstance(key, str) or not _OPTION_KEY.match(key):
        hint = " (write options without leading dashes, e.g. trainer.max_steps)" if str(key).startswith("-") else ""
        raise ValueError(
            f"{key!r} is not a dotted `lemurs fit` option such as trainer.max_steps or "
            f"model.backbone_options.hidden_features{hint}"
        )
    if key in MANAGED_OPTIONS:
        raise ValueError(f"option {key!r} is set by the sweep itself; {MANAGED_OPTIONS[key]}")
    return key


def _mapping(value: Any) -> dict[Any, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"must be a mapping of dotted `lemurs fit` options to values, got {_kind(value)}")
    return value


def _configs(value: Any) -> list[str]:
    value = [value] if isinstance(value, str) else value
    if not isinstance(value, list) or not all(isinstance(c, str) and c for c in value):
        raise ValueError(f"must be a list of config file paths, got {value!r}")
    return value


def _jobs(value: Any) -> int | None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"must be a positive integer, got {value!r}")
    return value


def _run_config(value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ValueError("must be a path template such as configs/experiments/{task}-{backbone}.yaml")
    try:
        value.format(task="t", backbone="b", seed=0)
    except (KeyError, IndexError, ValueError) as error:
        raise ValueError(f"has an unknown placeholder {error}; valid: {{task}}, {{backbone}}, {{seed}} (in {value!r})") from None
    return value


def _description(value: Any) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ValueError("must be a string")
    return value


def _runs(value: Any) -> list[Any]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise ValueError("must be a list of {task, backbone, seed, overrides} mappings")
    return value


def canonical_name(kind: str, name: Any) -> str:
    """The registry's canonical name of a ``task`` or ``backbone`` (aliases resolved);
    ``ValueError`` naming the valid ones for an unknown name."""
    from lemurs.registry import UnknownNameError

    if not isinstance(name, str):
        raise ValueError(f"a {kind} name must be a string, got {_kind(name)} {name!r}")
    if kind == "task":
        from lemurs.tasks import TASKS as registry
    else:
        from lemurs.backbones import BACKBONES as registry
    try:
        return registry.resolve(name)
    except UnknownNameError as error:
        raise ValueError(str(error)) from None


def _check_names(info: ValidationInfo) -> bool:
    return bool((info.context or {}).get("check_names", True))


SafeName = Annotated[str, BeforeValidator(_safe_name)]
Seed = Annotated[int, BeforeValidator(_seed)]
OptionKey = Annotated[str, BeforeValidator(_option_key)]
Overrides = Annotated[dict[OptionKey, Any], BeforeValidator(_mapping)]
Values = Annotated[list[Any], BeforeValidator(_values)]


# --------------------------------------------------------------------------------------
# The typed spec file
# --------------------------------------------------------------------------------------


class GridSpec(BaseModel):
    """``grid:``: the cartesian product of tasks, backbones, seeds and override axes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: Values
    backbone: Values
    seed: Annotated[list[Seed], BeforeValidator(_values)] = [0]
    overrides: Annotated[dict[OptionKey, Values], BeforeValidator(_mapping)] = {}

    @field_validator("task", "backbone")
    @classmethod
    def _registered(cls, names: list[Any], info: ValidationInfo) -> list[Any]:
        if not _check_names(info):
            return names
        canonical = [canonical_name(info.field_name, name) for name in names]
        if len(set(canonical)) != len(canonical):
            raise ValueError(f"names the same {info.field_name} twice (aliases count): {canonical}")
        return canonical


class ExplicitRun(BaseModel):
    """One entry of ``runs:``: a run added to the grid (or alone)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: SafeName | None = None
    task: Any
    backbone: Any
    seed: Seed = 0
    overrides: Overrides = {}

    @field_validator("task", "backbone")
    @classmethod
    def _registered(cls, name: Any, info: ValidationInfo) -> Any:
        return canonical_name(info.field_name, name) if _check_names(info) else name


class SpecFile(BaseModel):
    """A sweep spec file, key by key (the YAML form is in :mod:`lemurs.studies.sweep`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: SafeName
    description: Annotated[str | None, BeforeValidator(_description)] = None
    configs: Annotated[list[str], BeforeValidator(_configs)] = []
    run_config: Annotated[str | None, BeforeValidator(_run_config)] = None
    grid: GridSpec | None = None
    runs: Annotated[list[ExplicitRun], BeforeValidator(_runs)] = []
    overrides: Overrides = {}
    jobs: Annotated[int | None, BeforeValidator(_jobs)] = None

    @model_validator(mode="before")
    @classmethod
    def _grid_not_empty(cls, raw: Any) -> Any:
        if isinstance(raw, dict) and "grid" in raw and (not isinstance(raw["grid"], dict) or not raw["grid"]):
            raise ValueError(
                "'grid' is empty; give it lists under task, backbone and seed "
                "(and optionally overrides), or remove it and list 'runs'"
            )
        return raw

    @model_validator(mode="after")
    def _something_to_run(self) -> "SpecFile":
        if self.grid is None and not self.runs:
            raise ValueError("nothing to run; give a 'grid' (task, backbone, seed lists) or a list of 'runs'")
        return self


#: The models behind each place of a spec, for the valid keys named in an error.
_MODELS: dict[str, type[BaseModel]] = {"": SpecFile, "grid": GridSpec, "runs": ExplicitRun}
TOP_LEVEL_KEYS = tuple(SpecFile.model_fields)
GRID_KEYS = tuple(GridSpec.model_fields)
RUN_KEYS = tuple(ExplicitRun.model_fields)


def _label(location: tuple[Any, ...]) -> str:
    """``("grid", "seed", 0)`` -> ``grid.seed[0]``; ``("runs", 0)`` -> ``runs[0]``."""
    text = ""
    for part in location:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _suggest(key: str, valid: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(str(key), list(valid), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _describe(error: Mapping[str, Any]) -> str:
    """One pydantic error as the sentence a spec's author reads."""
    location = tuple(part for part in error["loc"] if part != "[key]")
    kind, message = error["type"], str(error["msg"]).removeprefix("Value error, ")
    parent, key = location[:-1], location[-1] if location else ""
    if kind == "extra_forbidden":
        model = _MODELS.get(str(parent[0]) if parent else "", SpecFile)
        valid = tuple(model.model_fields)
        where = f"{_label(parent)}: " if parent else ""
        return f"{where}unknown key {key!r}{_suggest(str(key), valid)}; valid keys: {', '.join(valid)}"
    if kind == "missing":
        return f"{_label(parent) or 'the spec'} needs a {key!r}"
    if not location:
        return message
    if kind != "value_error":
        message = f"{message[:1].lower()}{message[1:]}, got {_kind(error.get('input'))} {error.get('input')!r}"
        return f"{_label(location)}: {message}"
    if message.startswith(("must ", "is ", "lists ", "names ", "has ")):
        label = f"'{location[0]}'" if len(location) == 1 else _label(location)
        return f"{label} {message}"
    return f"{_label(location if error['loc'][-1] != '[key]' else parent)}: {message}"


# --------------------------------------------------------------------------------------
# The validated spec
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec.

    ``configs`` and ``run_config`` are kept as written; :func:`lemurs.studies.sweep.plan.resolve_config_path`
    finds them. ``grid`` holds the axes as lists (``task``, ``backbone``, ``seed``) and
    ``grid_overrides`` the override axes (dotted option -> list of values), in spec order.
    """

    name: str
    path: Path | None
    configs: tuple[str, ...]
    run_config: str | None
    grid: dict[str, list[Any]] | None
    grid_overrides: dict[str, list[Any]]
    runs: tuple[dict[str, Any], ...]
    overrides: dict[str, Any]
    jobs: int | None
    description: str | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


def _read(source: str | os.PathLike | Mapping[str, Any]) -> tuple[dict[str, Any], Path | None]:
    if isinstance(source, Mapping):
        return dict(source), None
    path = Path(source)
    if not path.is_file():
        raise SweepSpecError(f"sweep spec {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise SweepSpecError(f"sweep spec {str(path)!r} is not valid YAML: {error}") from None
    if not isinstance(raw, dict):
        raise SweepSpecError(f"sweep spec {str(path)!r} must be a YAML mapping with keys {', '.join(TOP_LEVEL_KEYS)}")
    return raw, path


def load_spec(source: str | os.PathLike | Mapping[str, Any], *, check_names: bool = True) -> SweepSpec:
    """Read and validate a sweep spec (a YAML path or an already-parsed mapping).

    Raises :class:`SweepSpecError` naming the problem and the valid choices for an unknown
    key, an empty or non-list grid axis, an unknown task or backbone (checked against the
    registries unless ``check_names`` is false), a bad seed, an option the sweep sets
    itself, or a spec with nothing to run.
    """
    raw, path = _read(source)
    where = str(path) if path else "sweep spec"
    data = dict(raw)
    if "name" not in data and path is not None:
        data["name"] = path.stem
    try:
        spec = SpecFile.model_validate(data, context={"check_names": check_names})
    except ValidationError as error:
        problems = [_describe(problem) for problem in error.errors(include_url=False)]
        more = f" (and {len(problems) - 1} more problem{'s' if len(problems) > 2 else ''})" if len(problems) > 1 else ""
        raise SweepSpecError(f"{where}: {problems[0]}{more}") from None
    grid = None
    if spec.grid is not None:
        grid = {"task": list(spec.grid.task), "backbone": list(spec.grid.backbone), "seed": list(spec.grid.seed)}
    runs = []
    for run in spec.runs:
        entry = {"task": run.task, "backbone": run.backbone, "seed": run.seed, "overrides": dict(run.overrides)}
        if run.name is not None:
            entry["name"] = run.name
        runs.append(entry)
    return SweepSpec(
        name=spec.name,
        path=path,
        configs=tuple(spec.configs),
        run_config=spec.run_config,
        grid=grid,
        grid_overrides={key: list(values) for key, values in (spec.grid.overrides if spec.grid else {}).items()},
        runs=tuple(runs),
        overrides=dict(spec.overrides),
        jobs=spec.jobs,
        description=spec.description,
        raw=raw,
    )


__all__ = [
    "AXES",
    "AXIS_OPTIONS",
    "ExplicitRun",
    "GridSpec",
    "MANAGED_OPTIONS",
    "SpecFile",
    "SweepSpec",
    "canonical_name",
    "load_spec",
]
