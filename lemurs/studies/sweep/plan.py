"""From a spec to runs: the grid's expansion, run names, ``lemurs fit`` arguments and their check."""

from __future__ import annotations

import itertools
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from lemurs.studies.sweep.errors import SweepSpecError
from lemurs.studies.sweep.spec import AXIS_OPTIONS, SweepSpec

@dataclass
class RunPlan:
    """One ``lemurs fit`` run of a sweep.

    ``axes`` are the run's own overrides (its grid override values or an explicit run's
    overrides; they name it), ``options`` every option the sweep passes (fixed overrides,
    then the axes, which win).
    """

    name: str
    task: str
    backbone: str
    seed: int
    axes: dict[str, Any]
    options: dict[str, Any]
    configs: list[str]

    def arguments(self, run_root: Path, resume: bool = False) -> list[str]:
        """The ``lemurs fit`` arguments (after ``fit``) of this run."""
        arguments: list[str] = []
        for config in self.configs:
            arguments += ["--config", config]
        arguments.append(f"--{AXIS_OPTIONS['task']}={self.task}")
        arguments.append(f"--{AXIS_OPTIONS['backbone']}={self.backbone}")
        arguments.append(f"--{AXIS_OPTIONS['seed']}={self.seed}")
        arguments += [f"--{key}={format_option_value(value)}" for key, value in self.options.items()]
        arguments += ["--run_root", str(run_root), "--run_name", self.name]
        if resume:
            arguments += ["--ckpt_path", "last"]
        return arguments


def format_option_value(value: Any) -> str:
    """A value as ``lemurs fit`` (jsonargparse) reads it on the command line.

    Strings are passed as they are; ``None`` is ``null``, booleans ``true``/``false``, floats
    keep a decimal point (``1.0e-05``); lists and mappings are YAML flow style (``[8, 8]``).
    """
    if isinstance(value, str):
        return value
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value) or math.isinf(value):
            return {"nan": ".nan", "inf": ".inf", "-inf": "-.inf"}[repr(value)]
        text = repr(value)
        if "e" in text and "." not in text:  # YAML reads 1e-05 as a string, 1.0e-05 as a float
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
        return text
    if isinstance(value, int):
        return repr(value)
    # lists and mappings: YAML flow style, which jsonargparse reads back exactly ([8, 8])
    return yaml.safe_dump(value, default_flow_style=True, width=float("inf")).strip()


def _slug(value: Any) -> str:
    """A short, filesystem-safe rendering of an override value for run names."""
    if value is None:
        text = "none"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = format(value, "g")
    elif isinstance(value, (list, tuple)):
        text = "x".join(_slug(item) for item in value) if value else "empty"
    elif isinstance(value, dict):
        text = "_".join(f"{_key_slug(str(k))}{_slug(v)}" for k, v in value.items()) or "empty"
    else:
        text = str(value)
    text = re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_")
    return text or "empty"


def _key_slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "", key)


def _axis_labels(keys: Sequence[str]) -> dict[str, str]:
    """Short labels for override axes: the last dotted component, longer where two collide."""
    labels: dict[str, str] = {}
    for key in keys:
        parts = key.split(".")
        for depth in range(1, len(parts) + 1):
            label = _key_slug("".join(parts[-depth:]))
            clashes = [other for other in keys if other != key and _key_slug("".join(other.split(".")[-depth:])) == label]
            if not clashes or depth == len(parts):
                labels[key] = label
                break
    return labels


def run_name(task: str, backbone: str, seed: int, axes: Mapping[str, Any], labels: Mapping[str, str] | None = None) -> str:
    """``{task}-{backbone}-s{seed}`` plus ``-{key}{value}`` per override axis (``-robots8``)."""
    labels = labels or _axis_labels(list(axes))
    return "-".join([f"{task}-{backbone}-s{seed}", *(f"{labels[key]}{_slug(value)}" for key, value in axes.items())])


def _run_configs(spec: SweepSpec, task: str, backbone: str, seed: int) -> list[str]:
    configs = list(spec.configs)
    if spec.run_config:
        configs.append(spec.run_config.format(task=task, backbone=backbone, seed=seed))
    return configs


def expand_runs(spec: SweepSpec) -> list[RunPlan]:
    """Every run of ``spec``: the grid's cartesian product (in spec order), then the explicit runs.

    An explicit run identical to a grid run is listed once; two different runs with the same
    name are a :class:`SweepSpecError`.
    """
    plans: list[RunPlan] = []
    if spec.grid is not None:
        keys = list(spec.grid_overrides)
        labels = _axis_labels(keys)
        for task, backbone, seed in itertools.product(spec.grid["task"], spec.grid["backbone"], spec.grid["seed"]):
            for values in itertools.product(*(spec.grid_overrides[key] for key in keys)):
                axes = dict(zip(keys, values))
                plans.append(
                    RunPlan(
                        name=run_name(task, backbone, seed, axes, labels),
                        task=task,
                        backbone=backbone,
                        seed=seed,
                        axes=axes,
                        options={**spec.overrides, **axes},
                        configs=_run_configs(spec, task, backbone, seed),
                    )
                )
    for run in spec.runs:
        axes = dict(run["overrides"])
        plans.append(
            RunPlan(
                name=run.get("name") or run_name(run["task"], run["backbone"], run["seed"], axes),
                task=run["task"],
                backbone=run["backbone"],
                seed=run["seed"],
                axes=axes,
                options={**spec.overrides, **axes},
                configs=_run_configs(spec, run["task"], run["backbone"], run["seed"]),
            )
        )
    unique: dict[str, RunPlan] = {}
    for plan in plans:
        previous = unique.get(plan.name)
        if previous is None:
            unique[plan.name] = plan
        elif (previous.task, previous.backbone, previous.seed, previous.options, previous.configs) != (
            plan.task,
            plan.backbone,
            plan.seed,
            plan.options,
            plan.configs,
        ):
            raise SweepSpecError(
                f"two different runs are both named {plan.name!r}: {previous.options} and {plan.options}; "
                "give the explicit run a 'name'"
            )
    return list(unique.values())


def resolve_config_path(path: str, spec_path: Path | None) -> Path:
    """A config file of the spec: absolute, else relative to the working directory, else to
    the spec's directory or one of its parents (so ``configs/base.yaml`` is found from
    ``configs/sweeps/x.yaml`` wherever the sweep is started)."""
    candidate = Path(path)
    if candidate.is_absolute():
        return candidate
    places = [Path.cwd()]
    if spec_path is not None:
        places += [spec_path.resolve().parent, *spec_path.resolve().parents]
    for place in places:
        if (place / candidate).is_file():
            return (place / candidate).resolve()
    return (Path.cwd() / candidate).resolve()


def _resolve_configs(spec: SweepSpec, plans: list[RunPlan]) -> None:
    """Make every plan's config paths absolute; a missing file is a :class:`SweepSpecError`."""
    missing: dict[str, list[str]] = {}
    for plan in plans:
        resolved = []
        for config in plan.configs:
            path = resolve_config_path(config, spec.path)
            if not path.is_file():
                missing.setdefault(config, []).append(plan.name)
            resolved.append(str(path))
        plan.configs = resolved
    if missing:
        lines = [f"  {config} (needed by {len(names)} run(s), e.g. {names[0]})" for config, names in missing.items()]
        raise SweepSpecError(
            "config files of the sweep do not exist (looked in the working directory and next to the spec):\n"
            + "\n".join(lines)
        )


def plan_runs(spec: SweepSpec) -> list[RunPlan]:
    """:func:`expand_runs` with every config path made absolute; a config file that does
    not exist is a :class:`SweepSpecError` (before anything runs)."""
    plans = expand_runs(spec)
    _resolve_configs(spec, plans)
    return plans


def check_plans(plans: Sequence[RunPlan], runs_dir: Path, spec_path: Any = None, only_if_all_fail: bool = False) -> None:
    """Raise :class:`SweepSpecError` naming the first run whose options ``lemurs fit`` would reject
    (with ``only_if_all_fail``, only when every run would)."""
    from lemurs.training.fit_check import check_fit_arguments

    if not plans:
        return
    errors = check_fit_arguments([plan.arguments(runs_dir) for plan in plans])
    bad = [(plan, error) for plan, error in zip(plans, errors) if error is not None]
    if bad and (len(bad) == len(plans) or not only_if_all_fail):
        plan, error = bad[0]
        where = f"{spec_path}: " if isinstance(spec_path, (str, os.PathLike)) else ""
        more = f" (and {len(bad) - 1} more runs)" if len(bad) > 1 else ""
        raise SweepSpecError(f"{where}run {plan.name}{more}: {error}")


__all__ = ["RunPlan", "check_plans", "expand_runs", "format_option_value", "plan_runs", "resolve_config_path", "run_name"]
