"""``lemurs sweep SPEC.yaml``: a grid of ``lemurs fit`` runs over tasks, backbones, seeds and overrides.

A sweep spec is a YAML file::

    name: paper_comparison            # sweep directory default: sweeps/<name>
    configs: [configs/base.yaml]      # passed in order as --config to every `lemurs fit`
    run_config: configs/experiments/{task}-{backbone}.yaml   # optional, formatted per run
    grid:                             # cartesian product; task, backbone, seed are the named axes
      task: [fixed_swapping, time_varying_swapping, flocking]
      backbone: [self_attention, mlp, gnn, gnnsa]
      seed: [0, 1, 2]
      overrides:                      # optional: any dotted `lemurs fit` option -> list of values
        data.robots: [4, 8, 16]
    runs:                             # optional explicit list, added to the grid (or alone)
      - {task: flocking, backbone: self_attention, seed: 0, overrides: {model.j_form: general}}
    overrides:                        # fixed options for every run
      trainer.max_steps: 3000
    jobs: 2                           # optional: default for --jobs

Every run's options are checked as ``lemurs fit`` will check them (parsed, names resolved,
the policy built as a dry run) before anything runs: ``--dry-run`` rejects a spec with any run
``lemurs fit`` would refuse (an unknown option is named with the valid ones), and a real
invocation refuses a spec in which no run could start (a few bad runs fail on their own, logged).

Every run is one ``lemurs fit`` process (nothing is shared between runs, wandb state
included)::

    lemurs fit --config C1 ... --config RUN_CONFIG --data.task=T --model.backbone=B
               --seed_everything=S --KEY=VALUE ... --run_root SWEEP_DIR/runs --run_name NAME

named ``{task}-{backbone}-s{seed}`` plus ``-{key}{value}`` for each grid override axis
(``-robots8``, ``-hiddenfeatures8x8``). Its stdout and stderr go to ``SWEEP_DIR/runs/NAME.log``
and the run itself to ``SWEEP_DIR/runs/NAME/`` (the run-directory layout of ``lemurs fit``:
``config.yaml``, ``metrics.csv``, ``checkpoints/``, ``wandb/``, ``summary.json``).

The sweep index ``SWEEP_DIR/index.json`` (and ``index.csv``) lists every run with its
options, command, status, directory, log and final metrics (from the run's ``summary.json``);
it is rewritten atomically whenever a run starts or ends. Statuses:

- ``pending``: not started yet; ``running``: started (with Ray: submitted to the cluster);
- ``completed``: ``summary.json`` says completed — later invocations skip it;
- ``failed``: the process failed or ``summary.json`` says failed; later invocations report it
  with its log and leave it alone unless ``--rerun-failed`` (the failed attempt's directory
  and log are kept, moved to ``SWEEP_DIR/attempts/NAME.failed-K``);
- ``interrupted``: stopped by Ctrl-C (or SIGTERM) of the sweep, or left ``running`` by a sweep
  that was killed; the next invocation resumes it from ``checkpoints/last.ckpt``
  (``--ckpt_path last``), or restarts it when there is no checkpoint yet (the partial attempt
  is kept as ``SWEEP_DIR/attempts/NAME.incomplete-K``);
- ``skipped``: left out of this invocation by ``--only`` and never run.

Nothing the sweep finds is deleted: a changed spec keeps the earlier one as
``spec.previous-K.yaml``, an unreadable index is kept as ``index.unreadable-K.json``, and one
sweep directory is used by one ``lemurs sweep`` at a time (a lock file). Completed runs are not
redone when the spec changes; the index notes the difference (use a new ``--sweep-dir``).

Launchers: ``local`` (default) runs ``--jobs`` processes at a time, each with
``OMP_NUM_THREADS = max(1, cores // jobs)``; ``ray`` runs every run as a Ray task on an existing
cluster (``--ray-address``; ``--ray-cpus-per-run`` CPUs each; the sweep directory and the
configs must be on a filesystem every node sees). Ray is an optional extra:
``pip install 'lemurs[ray]'``. ``--export-wandb FILE`` writes the grid as a wandb sweep config
for ``wandb sweep FILE`` + ``wandb agent`` on many machines instead of running it.

Python: :func:`run_sweep` (the verb), :func:`load_spec`, :func:`expand_runs` /
:func:`plan_runs`, :func:`export_wandb_sweep`, :func:`load_index`.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import difflib
import fnmatch
import io
import itertools
import json
import math
import os
import re
import shlex
import signal
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import yaml

from lemurs.files import atomic_write_text
from lemurs.launch import LocalLauncher, execute_logged, materialise

# --------------------------------------------------------------------------------------
# The spec
# --------------------------------------------------------------------------------------

TOP_LEVEL_KEYS = ("name", "description", "configs", "run_config", "grid", "runs", "overrides", "jobs")
GRID_KEYS = ("task", "backbone", "seed", "overrides")
RUN_KEYS = ("name", "task", "backbone", "seed", "overrides")
AXES = ("task", "backbone", "seed")

# The ``lemurs fit`` option behind each named axis.
AXIS_OPTIONS = {"task": "data.task", "backbone": "model.backbone", "seed": "seed_everything"}
# Options the sweep sets itself; an override may not set them.
MANAGED_OPTIONS = {
    "data.task": "use grid.task or a run's task",
    "model.backbone": "use grid.backbone or a run's backbone",
    "seed_everything": "use grid.seed or a run's seed",
    "run_root": "the sweep puts every run under SWEEP_DIR/runs",
    "run_name": "the sweep names runs {task}-{backbone}-s{seed}[-{key}{value}...]",
    "ckpt_path": "the sweep resumes interrupted runs with --ckpt_path last itself",
    "config": "list config files under the spec's 'configs' or 'run_config'",
}
DEFAULT_FIT_COMMAND = ("{python}", "-m", "lemurs.cli", "fit")
# Environment variables the Ray launcher forwards to its tasks (local children inherit all).
FORWARDED_ENV_PREFIXES = ("LEMURS_", "WANDB_")
STATUSES = ("pending", "running", "completed", "failed", "interrupted", "skipped")
METRIC_KEYS = (
    "best_val_loss",
    "final_val_loss",
    "untrained_val_loss",
    "parameters",
    "steps",
    "wall_time_s",
    "robots",
    "data_seed",
)
_OPTION_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


class SweepSpecError(ValueError):
    """A malformed sweep spec; raised before anything runs."""


class SweepError(RuntimeError):
    """A sweep that cannot run (missing launcher, busy sweep directory, no matching run)."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring for the YAML form).

    ``configs`` and ``run_config`` are kept as written; :func:`resolve_config_path` finds
    them. ``grid`` holds the axes as lists (``task``, ``backbone``, ``seed``) and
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


def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _suggest(key: str, valid: Iterable[str]) -> str:
    close = difflib.get_close_matches(str(key), list(valid), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_keys(mapping: Mapping[str, Any], valid: Sequence[str], where: str) -> None:
    for key in mapping:
        if key not in valid:
            raise SweepSpecError(
                f"{where}: unknown key {key!r}{_suggest(key, valid)}; valid keys: {', '.join(valid)}"
            )


def _check_option_key(key: Any, where: str) -> str:
    if not isinstance(key, str) or not _OPTION_KEY.match(key):
        hint = " (write options without leading dashes, e.g. trainer.max_steps)" if str(key).startswith("-") else ""
        raise SweepSpecError(
            f"{where}: {key!r} is not a dotted `lemurs fit` option such as trainer.max_steps or "
            f"model.backbone_options.hidden_features{hint}"
        )
    if key in MANAGED_OPTIONS:
        raise SweepSpecError(f"{where}: option {key!r} is set by the sweep itself; {MANAGED_OPTIONS[key]}")
    return key


def _check_list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list):
        raise SweepSpecError(
            f"{where} must be a list of values, got {_kind(value)} {value!r} (write [{value!r}] for a single value)"
            if not isinstance(value, (dict, type(None)))
            else f"{where} must be a list of values, got {_kind(value)} {value!r}"
        )
    if not value:
        raise SweepSpecError(f"{where} is empty: a grid axis needs at least one value")
    seen: list[Any] = []
    for item in value:
        if item in seen:
            raise SweepSpecError(f"{where} lists {item!r} twice")
        seen.append(item)
    return value


def _check_seed(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise SweepSpecError(f"{where}: a seed must be a non-negative integer, got {_kind(value)} {value!r}")
    return value


def _canonical(kind: str, name: Any, where: str) -> str:
    """The registry's canonical name for a task or backbone (aliases resolved)."""
    from lemurs.registry import UnknownNameError

    if not isinstance(name, str):
        raise SweepSpecError(f"{where}: a {kind} name must be a string, got {_kind(name)} {name!r}")
    if kind == "task":
        from lemurs.tasks import TASKS as registry
    else:
        from lemurs.backbones import BACKBONES as registry
    try:
        return registry.resolve(name)
    except UnknownNameError as error:
        raise SweepSpecError(f"{where}: {error}") from None


def _check_overrides(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepSpecError(f"{where} must be a mapping of dotted `lemurs fit` options to values, got {_kind(value)}")
    return {_check_option_key(key, where): item for key, item in value.items()}


def load_spec(source: str | os.PathLike | Mapping[str, Any], *, check_names: bool = True) -> SweepSpec:
    """Read and validate a sweep spec (a YAML path or an already-parsed mapping).

    Raises :class:`SweepSpecError` naming the problem and the valid choices for an unknown
    key, an empty or non-list grid axis, an unknown task or backbone (checked against the
    registries unless ``check_names`` is false), a bad seed, an option the sweep sets
    itself, or a spec with nothing to run.
    """
    path: Path | None = None
    if isinstance(source, Mapping):
        raw = dict(source)
    else:
        path = Path(source)
        if not path.is_file():
            raise SweepSpecError(f"sweep spec {str(path)!r} does not exist")
        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            raise SweepSpecError(f"sweep spec {str(path)!r} is not valid YAML: {error}") from None
        if not isinstance(raw, dict):
            raise SweepSpecError(f"sweep spec {str(path)!r} must be a YAML mapping with keys {', '.join(TOP_LEVEL_KEYS)}")
    where = str(path) if path else "sweep spec"
    _check_keys(raw, TOP_LEVEL_KEYS, where)

    name = raw.get("name", path.stem if path else None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise SweepSpecError(
            f"{where}: 'name' must be a filesystem-safe string (letters, digits, . _ + -), got {name!r}"
        )
    description = raw.get("description")
    if description is not None and not isinstance(description, str):
        raise SweepSpecError(f"{where}: 'description' must be a string")

    configs = raw.get("configs", [])
    if isinstance(configs, str):
        configs = [configs]
    if not isinstance(configs, list) or not all(isinstance(c, str) and c for c in configs):
        raise SweepSpecError(f"{where}: 'configs' must be a list of config file paths, got {configs!r}")

    run_config = raw.get("run_config")
    if run_config is not None:
        if not isinstance(run_config, str) or not run_config:
            raise SweepSpecError(f"{where}: 'run_config' must be a path template such as configs/experiments/{{task}}-{{backbone}}.yaml")
        try:
            run_config.format(task="t", backbone="b", seed=0)
        except (KeyError, IndexError, ValueError) as error:
            raise SweepSpecError(
                f"{where}: 'run_config' {run_config!r} has an unknown placeholder {error}; valid: {{task}}, {{backbone}}, {{seed}}"
            ) from None

    jobs = raw.get("jobs")
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise SweepSpecError(f"{where}: 'jobs' must be a positive integer, got {jobs!r}")

    overrides = _check_overrides(raw.get("overrides"), f"{where}: overrides")

    grid: dict[str, list[Any]] | None = None
    grid_overrides: dict[str, list[Any]] = {}
    if "grid" in raw:
        raw_grid = raw["grid"]
        if not isinstance(raw_grid, dict) or not raw_grid:
            raise SweepSpecError(
                f"{where}: 'grid' is empty; give it lists under task, backbone and seed "
                f"(and optionally overrides), or remove it and list 'runs'"
            )
        _check_keys(raw_grid, GRID_KEYS, f"{where}: grid")
        for axis in ("task", "backbone"):
            if axis not in raw_grid:
                raise SweepSpecError(f"{where}: grid needs a list under {axis!r}")
        grid = {
            "task": _check_list(raw_grid["task"], f"{where}: grid.task"),
            "backbone": _check_list(raw_grid["backbone"], f"{where}: grid.backbone"),
            "seed": _check_list(raw_grid.get("seed", [0]), f"{where}: grid.seed"),
        }
        grid["seed"] = [_check_seed(seed, f"{where}: grid.seed") for seed in grid["seed"]]
        if check_names:
            for axis in ("task", "backbone"):
                grid[axis] = [_canonical(axis, value, f"{where}: grid.{axis}") for value in grid[axis]]
                if len(set(grid[axis])) != len(grid[axis]):
                    raise SweepSpecError(f"{where}: grid.{axis} names the same {axis} twice (aliases count): {grid[axis]}")
        raw_axes = raw_grid.get("overrides") or {}
        if not isinstance(raw_axes, dict):
            raise SweepSpecError(f"{where}: grid.overrides must map dotted options to lists of values, got {_kind(raw_axes)}")
        for key, values in raw_axes.items():
            _check_option_key(key, f"{where}: grid.overrides")
            grid_overrides[key] = _check_list(values, f"{where}: grid.overrides.{key}")

    runs: list[dict[str, Any]] = []
    raw_runs = raw.get("runs", [])
    if raw_runs is None:
        raw_runs = []
    if not isinstance(raw_runs, list):
        raise SweepSpecError(f"{where}: 'runs' must be a list of {{task, backbone, seed, overrides}} mappings")
    for number, run in enumerate(raw_runs):
        here = f"{where}: runs[{number}]"
        if not isinstance(run, dict):
            raise SweepSpecError(f"{here} must be a mapping with keys {', '.join(RUN_KEYS)}, got {_kind(run)}")
        _check_keys(run, RUN_KEYS, here)
        for axis in ("task", "backbone"):
            if axis not in run:
                raise SweepSpecError(f"{here} needs a {axis!r}")
        entry = {
            "task": _canonical("task", run["task"], here) if check_names else run["task"],
            "backbone": _canonical("backbone", run["backbone"], here) if check_names else run["backbone"],
            "seed": _check_seed(run.get("seed", 0), here),
            "overrides": _check_overrides(run.get("overrides"), f"{here}.overrides"),
        }
        if "name" in run:
            if not isinstance(run["name"], str) or not _NAME.match(run["name"]):
                raise SweepSpecError(f"{here}: 'name' must be filesystem-safe (letters, digits, . _ + -), got {run['name']!r}")
            entry["name"] = run["name"]
        runs.append(entry)

    if grid is None and not runs:
        raise SweepSpecError(f"{where}: nothing to run; give a 'grid' (task, backbone, seed lists) or a list of 'runs'")
    return SweepSpec(
        name=name,
        path=path,
        configs=tuple(configs),
        run_config=run_config,
        grid=grid,
        grid_overrides=grid_overrides,
        runs=tuple(runs),
        overrides=overrides,
        jobs=jobs,
        description=description,
        raw=raw,
    )


# --------------------------------------------------------------------------------------
# Expansion: spec -> runs
# --------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------
# The sweep directory: index, summaries, atomic writes
# --------------------------------------------------------------------------------------

INDEX_COLUMNS = (
    "name",
    "task",
    "backbone",
    "seed",
    "overrides",
    "status",
    *METRIC_KEYS,
    "options",
    "configs",
    "error",
    "returncode",
    "attempts",
    "started",
    "finished",
    "duration_s",
    "run_dir",
    "log",
)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _json_default(value: Any) -> str:
    return str(value)  # paths and other plain values


def read_summary(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``summary.json`` (None when absent or unreadable)."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def load_index(sweep_dir: str | os.PathLike) -> dict[str, Any]:
    """``SWEEP_DIR/index.json``: ``{"name", "spec", "sweep_dir", "updated", "counts", "runs": [...]}``.

    Each run entry has ``name, task, backbone, seed, overrides, options, configs, command,
    status, run_dir, log, metrics`` (the ``summary.json`` numbers), ``error``, ``returncode``,
    ``attempts``, ``started``, ``finished``, ``duration_s``.
    """
    path = Path(sweep_dir) / "index.json"
    if not path.is_file():
        raise SweepError(f"{str(sweep_dir)!r} is not a sweep directory (no index.json); run 'lemurs sweep SPEC.yaml' first")
    try:
        index = json.loads(path.read_text())
    except ValueError as error:
        raise SweepError(f"{str(path)!r} is not valid JSON: {error}") from None
    if not isinstance(index, dict) or not isinstance(index.get("runs"), list):
        raise SweepError(f"{str(path)!r} is not a lemurs sweep index (no 'runs' list)")
    return index


def _csv_cell(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=False)
    return "" if value is None else value


def _write_index(sweep_dir: Path, index: dict[str, Any]) -> None:
    index["updated"] = _now()
    counts = {status: 0 for status in STATUSES}
    for entry in index["runs"]:
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    index["counts"] = counts
    atomic_write_text(sweep_dir / "index.json", json.dumps(index, indent=2, default=_json_default) + "\n")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(INDEX_COLUMNS), extrasaction="ignore")
    writer.writeheader()
    for entry in index["runs"]:
        row = {key: _csv_cell(entry.get(key)) for key in INDEX_COLUMNS}
        for key in METRIC_KEYS:
            row[key] = _csv_cell((entry.get("metrics") or {}).get(key))
        writer.writerow(row)
    atomic_write_text(sweep_dir / "index.csv", buffer.getvalue())


@contextlib.contextmanager
def _sweep_lock(sweep_dir: Path) -> Iterator[None]:
    """One ``lemurs sweep`` per sweep directory at a time (an advisory ``flock``)."""
    import fcntl

    sweep_dir.mkdir(parents=True, exist_ok=True)
    handle = open(sweep_dir / ".lock", "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            owner = handle.read().strip() or "unknown"
            raise SweepError(
                f"another 'lemurs sweep' is running in {str(sweep_dir)!r} (pid {owner}); wait for it or use --sweep-dir"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        yield
    finally:
        handle.close()


def _set_aside(path: Path, label: str, folder: Path | None = None) -> Path | None:
    """Move ``path`` (an earlier attempt's directory or log, an earlier spec) to
    ``folder/NAME.{label}-K`` (``NAME.{label}-K.log`` for a file ``NAME.log``); never delete."""
    if not path.exists():
        return None
    folder = folder or path.parent
    folder.mkdir(parents=True, exist_ok=True)
    base, extension = (path.name, "") if path.is_dir() else (path.stem, path.suffix)
    for number in itertools.count(1):
        target = folder / f"{base}.{label}-{number}{extension}"
        if not target.exists():
            os.replace(path, target)
            return target
    raise AssertionError("unreachable")


_ERROR_LINE = re.compile(r"(\berror\b|^\s*\w+(Error|Exception|Diverged)\b)", re.IGNORECASE)


def failure_reason(log: Path, limit: int = 300) -> str:
    """The most telling line of a failed run's log: its last error message (``... error: ...``
    or a traceback's final ``SomethingError: ...``), else its last line."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [line for line in lines if line and not line.startswith("# lemurs sweep")]
    for line in reversed(lines):
        if _ERROR_LINE.search(line):
            return line[:limit]
    return lines[-1][:limit] if lines else ""


# --------------------------------------------------------------------------------------
# Launchers
# --------------------------------------------------------------------------------------


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as error:
        raise SweepError(
            "the 'ray' launcher needs Ray, an optional extra: pip install 'lemurs[ray]' "
            f"(or pip install 'ray[default]'); import failed: {error}"
        ) from None
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast when nothing listens at a ``HOST:PORT`` Ray address (``ray.init`` would retry
    for minutes). ``auto``, ``local`` and addresses without a port are left to Ray."""
    import socket

    target = address.split("://", 1)[-1]
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        return
    hosts = [host.strip("[]")]
    if hosts[0] in ("127.0.0.1", "localhost", "::1"):
        with contextlib.suppress(Exception):  # Ray itself connects to this node's address instead
            from ray._private.services import get_node_ip_address

            hosts.append(get_node_ip_address())
    for candidate in hosts:
        try:
            with socket.create_connection((candidate, int(port)), timeout=timeout):
                return
        except OSError:
            continue
    raise SweepError(
        f"could not connect to the Ray cluster at {address!r}: nothing listens there; start one with "
        "'ray start --head --port PORT' and pass its address with --ray-address HOST:PORT"
    )


class RayLauncher:
    """Every run a Ray task on an existing cluster, ``cpus_per_run`` CPUs each.

    The task runs the same ``lemurs fit`` command on whichever node Ray picks, with its log
    and run directory at the same paths — so the sweep directory and the configs must be on
    a filesystem every node sees (one machine, NFS, ...). The task's environment is its
    worker's plus this process's ``LEMURS_*`` and ``WANDB_*`` variables and
    ``OMP_NUM_THREADS = floor(cpus_per_run)``. Interrupting the sweep cancels the tasks; a
    cancelled task stops its ``lemurs fit`` process group.
    """

    def __init__(self, address: str | None, cpus_per_run: float, jobs: int | None = None) -> None:
        self.ray = _import_ray()
        self.address = address or os.environ.get("RAY_ADDRESS") or "auto"
        if cpus_per_run <= 0:
            raise SweepError(f"--ray-cpus-per-run must be positive, got {cpus_per_run}")
        self.cpus_per_run = cpus_per_run
        self.jobs = jobs
        _check_reachable(self.address)
        try:
            self.ray.init(address=self.address, log_to_driver=False)
        except Exception as error:  # ConnectionError, auth errors, ...
            raise SweepError(
                f"could not connect to the Ray cluster at {self.address!r} ({type(error).__name__}: {error}); "
                "start one with 'ray start --head' and pass its address with --ray-address HOST:PORT"
            ) from None
        threads = max(1, math.floor(cpus_per_run))
        # A task's environment is its worker's, not this process's: forward the variables that
        # configure a run (dataset cache, wandb) along with the thread count.
        forwarded = {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIXES)}
        self.env = {**forwarded, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}
        self.remote = self.ray.remote(num_cpus=cpus_per_run, max_retries=0)(execute_logged)
        self._running: dict[str, Any] = {}

    @property
    def capacity(self) -> int:
        return (self.jobs - len(self._running)) if self.jobs else 1_000_000

    def start(self, name: str, command: list[str], log_path: Path, header: str) -> None:
        command = list(command)
        if command and command[0] == sys.executable:
            command[0] = "{python}"  # the worker's interpreter
        self._running[name] = self.remote.remote(command, str(log_path), self.env, os.getcwd(), header)

    def poll(self, timeout: float) -> list[tuple[str, int]]:
        if not self._running:
            return []
        references = list(self._running.values())
        ready, _ = self.ray.wait(references, num_returns=len(references), timeout=timeout)
        finished = []
        for name, reference in list(self._running.items()):
            if reference in ready:
                del self._running[name]
                try:
                    code = int(self.ray.get(reference))
                except Exception as error:  # the task itself failed (worker died, ...)
                    code = -1
                    with contextlib.suppress(Exception):
                        print(f"ray task for {name} failed: {error}", file=sys.stderr)
                finished.append((name, code))
        return finished

    def stop_all(self) -> list[str]:
        names = list(self._running)
        for reference in self._running.values():
            with contextlib.suppress(Exception):
                self.ray.cancel(reference)
        if self._running:
            with contextlib.suppress(Exception):
                self.ray.wait(list(self._running.values()), num_returns=len(self._running), timeout=20)
        self._running.clear()
        return names

    def close(self) -> None:
        self.stop_all()
        with contextlib.suppress(Exception):
            self.ray.shutdown()


# --------------------------------------------------------------------------------------
# Running a sweep
# --------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the sweep directory, the index entries, and per-status counts.

    For a dry run ``runs`` holds the plan (with ``action`` and ``command``) and nothing was written.
    """

    sweep_dir: Path
    runs: list[dict[str, Any]]
    dry_run: bool = False
    interrupted: bool = False
    exported: Path | None = None

    @property
    def counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for entry in self.runs:
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        return counts

    def by_status(self, status: str) -> list[dict[str, Any]]:
        return [entry for entry in self.runs if entry["status"] == status]


def _entry(plan: RunPlan, runs_dir: Path, command: list[str]) -> dict[str, Any]:
    return {
        "name": plan.name,
        "task": plan.task,
        "backbone": plan.backbone,
        "seed": plan.seed,
        "overrides": plan.axes,
        "options": plan.options,
        "configs": plan.configs,
        "command": command,
        "status": "pending",
        "run_dir": str(runs_dir / plan.name),
        "log": str(runs_dir / f"{plan.name}.log"),
        "metrics": {},
        "error": None,
        "returncode": None,
        "attempts": 0,
        "previous_attempts": [],
        "started": None,
        "finished": None,
        "duration_s": None,
    }


def _metrics(summary: Mapping[str, Any] | None) -> dict[str, Any]:
    if not summary:
        return {}
    return {key: summary.get(key) for key in METRIC_KEYS if key in summary}


def _decide(entry: dict[str, Any], previous: Mapping[str, Any] | None, rerun_failed: bool) -> str:
    """What to do with a run: ``skip`` (completed), ``failed`` (leave it), ``rerun`` (a failed
    run, with ``--rerun-failed``), ``resume`` (from its last checkpoint), ``restart`` (an
    incomplete attempt without checkpoint) or ``run``."""
    run_dir = Path(entry["run_dir"])
    summary = read_summary(run_dir)
    previous_status = (previous or {}).get("status")
    if summary and summary.get("status") == "completed":
        return "skip"
    interrupted = previous_status in {"interrupted", "running"}
    failed = (summary and summary.get("status") == "failed" and not interrupted) or (
        previous_status == "failed" and not interrupted
    )
    if failed:
        return "rerun" if rerun_failed else "failed"
    if run_dir.exists():
        if (run_dir / "checkpoints" / "last.ckpt").is_file():
            return "resume"
        return "restart"
    return "run"


def _describe(action: str) -> str:
    return {
        "skip": "skip (completed)",
        "failed": "leave (failed; --rerun-failed reruns it)",
        "run": "run",
        "resume": "resume from checkpoints/last.ckpt",
        "rerun": "rerun (the failed attempt is kept in attempts/NAME.failed-K)",
        "restart": "restart (the incomplete attempt is kept in attempts/NAME.incomplete-K)",
        "exclude": "exclude (--only)",
    }[action]


class _Progress:
    """Runs done / running / failed: a tqdm bar on a terminal, else one status line per event."""

    def __init__(self, total: int, name: str, enabled: bool) -> None:
        self.bar = None
        self.enabled = enabled
        self.total = total
        if enabled and total and sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=f"sweep {name}", unit="run", file=sys.stderr, dynamic_ncols=True)

    @staticmethod
    def status(counts: Mapping[str, int]) -> str:
        return f"completed {counts.get('completed', 0)}, running {counts.get('running', 0)}, failed {counts.get('failed', 0)}"

    def update(self, done: bool, counts: Mapping[str, int]) -> None:
        if self.bar is None:
            return
        if done:
            self.bar.update(1)
        self.bar.set_postfix_str(self.status(counts), refresh=True)

    def write(self, message: str) -> None:
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        elif self.enabled:
            print(message, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _format_metric(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def run_sweep(
    spec_path: str | os.PathLike | Mapping[str, Any],
    *,
    sweep_dir: str | os.PathLike | None = None,
    jobs: int | None = None,
    launcher: str = "local",
    ray_address: str | None = None,
    ray_cpus_per_run: float = 1.0,
    dry_run: bool = False,
    rerun_failed: bool = False,
    export_wandb: str | os.PathLike | None = None,
    only: Sequence[str] | str | None = None,
    command: Sequence[str] | None = None,
    progress: bool = True,
    poll_interval: float = 0.5,
    grace: float = 10.0,
) -> SweepResult:
    """Run (or plan, or export) the sweep ``spec_path``; the Python face of ``lemurs sweep``.

    Args:
        spec_path: the spec YAML (or a parsed mapping).
        sweep_dir: default ``sweeps/<name>``.
        jobs: parallel runs (local launcher; default the spec's ``jobs`` or 1). With Ray, the
            most runs in flight at once (default: all, Ray queues them by resources).
        launcher: ``local`` or ``ray``.
        ray_address: an existing cluster's address (default ``$RAY_ADDRESS`` or ``auto``).
        ray_cpus_per_run: CPUs Ray reserves for each run (also its ``OMP_NUM_THREADS``).
        dry_run: list the runs, what would happen to each and their commands; run nothing.
        rerun_failed: rerun runs that failed before (their old directory and log are kept aside).
        export_wandb: write a wandb sweep config to this file instead of running.
        only: shell-style globs on run names; the other runs are left alone.
        command: the program that trains one run (default ``python -m lemurs.cli fit``); the
            run's ``lemurs fit`` arguments are appended. For tests and wrappers.
        progress: show a progress bar and one line per finished run on stderr.
        poll_interval: seconds between checks of running processes.
        grace: seconds a stopped run gets between SIGTERM and SIGKILL.

    Returns:
        A :class:`SweepResult`. Raises :class:`SweepSpecError` for a bad spec or missing
        config files and :class:`SweepError` for an unusable launcher, both before any run starts.
    """
    if launcher not in ("local", "ray"):
        raise SweepError(f"unknown launcher {launcher!r}; valid launchers: local, ray")
    if jobs is not None and jobs < 1:
        raise SweepError(f"--jobs must be at least 1, got {jobs}")
    spec = load_spec(spec_path)
    plans = plan_runs(spec)
    sweep_dir = Path(sweep_dir) if sweep_dir is not None else Path("sweeps") / spec.name
    sweep_dir = sweep_dir.resolve()

    if export_wandb is not None:
        path = export_wandb_sweep(spec, export_wandb, plans=plans, sweep_dir=sweep_dir)
        return SweepResult(sweep_dir=sweep_dir, runs=[], dry_run=True, exported=path)

    patterns = [only] if isinstance(only, str) else list(only or [])
    selected = {plan.name for plan in plans if not patterns or any(fnmatch.fnmatchcase(plan.name, p) for p in patterns)}
    if patterns and not selected:
        examples = ", ".join(plan.name for plan in plans[:4])
        raise SweepError(f"--only {' '.join(patterns)!r} matches none of the {len(plans)} runs (e.g. {examples})")

    fit_command = materialise(command if command is not None else DEFAULT_FIT_COMMAND)
    if dry_run:
        previous = _previous_runs(sweep_dir, keep_aside=False)
        entries, actions = _plan_entries(plans, sweep_dir, fit_command, selected, rerun_failed, previous)
        if command is None:  # the options of every run it would start, checked as `lemurs fit` will
            check_plans([plan for plan in plans if actions[plan.name] in STARTING_ACTIONS], sweep_dir / "runs", spec_path)
        for entry in entries:
            entry["action"] = actions[entry["name"]]
        _print_plan(spec, sweep_dir, entries, launcher, jobs or spec.jobs or 1)
        return SweepResult(sweep_dir=sweep_dir, runs=entries, dry_run=True)

    with _sweep_lock(sweep_dir):  # decide what to run only once no other sweep can change it
        previous = _previous_runs(sweep_dir, keep_aside=True)
        entries, actions = _plan_entries(plans, sweep_dir, fit_command, selected, rerun_failed, previous)
        if command is None:  # refused when no run could start; a few bad runs fail on their own, logged
            starting = [plan for plan in plans if actions[plan.name] in STARTING_ACTIONS]
            check_plans(starting, sweep_dir / "runs", spec_path, only_if_all_fail=True)
        return _execute(
            spec,
            sweep_dir,
            entries,
            actions,
            launcher=launcher,
            jobs=jobs if jobs is not None else (spec.jobs or 1),
            jobs_given=jobs is not None,
            ray_address=ray_address,
            ray_cpus_per_run=ray_cpus_per_run,
            progress=progress,
            poll_interval=poll_interval,
            grace=grace,
        )


#: What :func:`_decide` says for a run that this invocation starts.
STARTING_ACTIONS = ("run", "resume", "restart", "rerun")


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


def _previous_runs(sweep_dir: Path, keep_aside: bool) -> list[dict[str, Any]]:
    """The run entries of an earlier invocation's index; an unreadable index is reported and,
    with ``keep_aside``, renamed ``index.unreadable-K.json`` (not overwritten)."""
    if not (sweep_dir / "index.json").is_file():
        return []
    try:
        runs = load_index(sweep_dir)["runs"]
        return [entry for entry in runs if isinstance(entry, dict) and "name" in entry]
    except SweepError as error:
        kept = _set_aside(sweep_dir / "index.json", "unreadable") if keep_aside else None
        print(f"warning: {error}" + (f"; kept as {kept}" if kept else "") + "; statuses come from the runs' summary.json", file=sys.stderr)
        return []


def _plan_entries(
    plans: list[RunPlan],
    sweep_dir: Path,
    fit_command: list[str],
    selected: set[str],
    rerun_failed: bool,
    previous_runs: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The index entries of a sweep (earlier attempts merged in) and what to do with each run."""
    runs_dir = sweep_dir / "runs"
    previous_index = {entry["name"]: entry for entry in previous_runs}
    entries: list[dict[str, Any]] = []
    actions: dict[str, str] = {}
    for plan in plans:
        previous = previous_index.get(plan.name)
        entry = _entry(plan, runs_dir, fit_command + plan.arguments(runs_dir))
        if previous:
            for key in ("attempts", "previous_attempts", "started", "finished", "duration_s", "returncode", "error", "metrics"):
                entry[key] = previous.get(key, entry[key])
            # 'running' in an index nobody holds the lock of: that sweep was killed
            entry["status"] = "interrupted" if previous.get("status") == "running" else previous.get("status", "pending")
        action = _decide(entry, previous, rerun_failed)
        if plan.name not in selected and action != "skip":
            action = "exclude"
        actions[plan.name] = action
        summary = read_summary(Path(entry["run_dir"]))
        if action == "skip":
            entry.update(status="completed", metrics=_metrics(summary), error=None)
            if previous and (previous.get("options"), previous.get("configs")) != (plan.options, plan.configs):
                entry["note"] = "completed earlier with other options or configs; use a new --sweep-dir to run the changed spec"
        elif action == "failed":
            entry["status"] = "failed"
            if summary:
                entry["metrics"] = _metrics(summary)
                entry["error"] = summary.get("error") or entry["error"]
        elif action == "exclude":
            if entry["status"] not in ("failed", "interrupted"):
                entry["status"] = "skipped"
        else:
            entry["status"] = "pending"
            if action == "resume":
                entry["command"] = fit_command + plan.arguments(runs_dir, resume=True)
        entries.append(entry)
    return entries, actions


def _print_plan(spec: SweepSpec, sweep_dir: Path, entries: list[dict[str, Any]], launcher: str, jobs: int) -> None:
    counts: dict[str, int] = {}
    for entry in entries:
        counts[entry["action"]] = counts.get(entry["action"], 0) + 1
    print(f"sweep {spec.name}: {len(entries)} runs -> {sweep_dir}")
    print(f"launcher {launcher}, jobs {jobs}; " + ", ".join(f"{_describe(a)}: {n}" for a, n in counts.items()))
    for number, entry in enumerate(entries, 1):
        print(f"[{number}/{len(entries)}] {entry['name']}: {_describe(entry['action'])}")
        print("    " + shlex.join(materialise(entry["command"])))


def _execute(
    spec: SweepSpec,
    sweep_dir: Path,
    entries: list[dict[str, Any]],
    actions: dict[str, str],
    *,
    launcher: str,
    jobs: int,
    jobs_given: bool,
    ray_address: str | None,
    ray_cpus_per_run: float,
    progress: bool,
    poll_interval: float,
    grace: float,
) -> SweepResult:
    runs_dir = sweep_dir / "runs"
    by_name = {entry["name"]: entry for entry in entries}
    queue = [entry for entry in entries if actions[entry["name"]] in ("run", "resume", "restart", "rerun")]
    engine: LocalLauncher | RayLauncher | None = None
    if queue:  # a launcher that cannot start fails here, before anything runs
        engine = (
            LocalLauncher(jobs, grace=grace)
            if launcher == "local"
            else RayLauncher(ray_address, ray_cpus_per_run, jobs=jobs if jobs_given else None)
        )
    runs_dir.mkdir(parents=True, exist_ok=True)
    _keep_spec(spec, sweep_dir)
    index = {
        "name": spec.name,
        "spec": str(spec.path.resolve()) if spec.path else None,
        "sweep_dir": str(sweep_dir),
        "launcher": launcher,
        "jobs": jobs,
        "created": _now(),
        "runs": entries,
    }
    with contextlib.suppress(SweepError):
        if (sweep_dir / "index.json").is_file():
            index["created"] = load_index(sweep_dir).get("created", index["created"])
    _write_index(sweep_dir, index)

    display = _Progress(len(queue), spec.name, progress)
    for entry in entries:
        if actions[entry["name"]] == "failed":
            display.write(f"failed earlier: {entry['name']} (log: {entry['log']}); --rerun-failed reruns it")
        if entry.get("note"):
            display.write(f"note: {entry['name']}: {entry['note']}")
    skipped = sum(1 for a in actions.values() if a == "skip")
    if skipped:
        display.write(f"{skipped} run(s) already completed: skipped")

    # SIGTERM stops the sweep like Ctrl-C (children are stopped, the index says which).
    previous_handler = None
    if _in_main_thread():
        previous_handler = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    interrupted = False
    try:
        waiting = list(queue)
        running: dict[str, float] = {}
        done = 0
        while engine is not None and (waiting or running):
            while waiting and engine.capacity > 0:
                entry = waiting.pop(0)
                _start(entry, actions[entry["name"]], engine, runs_dir)
                running[entry["name"]] = time.monotonic()
                _write_index(sweep_dir, index)
                display.update(False, _counts(entries))
            for name, code in engine.poll(poll_interval):
                entry = by_name[name]
                _finish(entry, code, time.monotonic() - running.pop(name))
                done += 1
                _write_index(sweep_dir, index)
                display.update(True, _counts(entries))
                display.write(f"{_finished_line(done, len(queue), entry)} | {display.status(_counts(entries))}")
    except KeyboardInterrupt:
        interrupted = True
        stopped = engine.stop_all() if engine is not None else []
        for name in stopped:
            by_name[name].update(
                status="interrupted", finished=_now(), error="stopped by an interrupt of the sweep; run the sweep again to resume it"
            )
        display.write(
            f"sweep interrupted: stopped {len(stopped)} run(s) ({', '.join(stopped) or 'none'}); "
            "run the same command again to resume"
        )
    finally:
        if engine is not None:
            engine.close()
        _write_index(sweep_dir, index)
        display.close()
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)
    failed = [entry for entry in entries if entry["status"] == "failed"]
    if progress and failed:
        print(f"{len(failed)} failed run(s):", file=sys.stderr)
        for entry in failed:
            reason = (entry.get("error") or "").strip().splitlines()
            print(f"  {entry['name']}: {reason[-1] if reason else 'failed'} (log: {entry['log']})", file=sys.stderr)
    return SweepResult(sweep_dir=sweep_dir, runs=entries, interrupted=interrupted)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _counts(entries: list[dict[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for entry in entries:
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
    return counts


def _keep_spec(spec: SweepSpec, sweep_dir: Path) -> None:
    """Keep the spec next to its runs (``spec.yaml``); a different earlier spec is renamed, not lost."""
    text = spec.path.read_text() if spec.path else yaml.safe_dump(spec.raw, sort_keys=False)
    target = sweep_dir / "spec.yaml"
    if target.is_file():
        if target.read_text() == text:
            return
        _set_aside(target, "previous")
    atomic_write_text(target, text)


def _start(entry: dict[str, Any], action: str, engine: LocalLauncher | RayLauncher, runs_dir: Path) -> None:
    run_dir, log = Path(entry["run_dir"]), Path(entry["log"])
    if action in ("restart", "rerun"):
        label = "failed" if action == "rerun" else "incomplete"
        attempts = runs_dir.parent / "attempts"
        kept = [str(p) for p in (_set_aside(run_dir, label, attempts), _set_aside(log, label, attempts)) if p is not None]
        entry["previous_attempts"] = list(entry.get("previous_attempts") or []) + kept
    entry["attempts"] = int(entry.get("attempts") or 0) + 1
    entry.update(status="running", started=_now(), finished=None, error=None, returncode=None, duration_s=None, metrics={})
    header = (
        f"# lemurs sweep: attempt {entry['attempts']} ({_describe(action)}) started {entry['started']}\n"
        f"# {shlex.join(materialise(entry['command']))}\n"
    )
    try:
        engine.start(entry["name"], entry["command"], log, header)
    except OSError as error:
        entry.update(status="failed", error=f"could not start: {error}", finished=_now())
        raise SweepError(f"could not start {entry['command'][0]!r}: {error}") from error


def _finish(entry: dict[str, Any], code: int, seconds: float) -> None:
    summary = read_summary(Path(entry["run_dir"]))
    entry["returncode"] = code
    entry["finished"] = _now()
    entry["duration_s"] = round(seconds, 3)
    entry["metrics"] = _metrics(summary)
    if summary and summary.get("status") == "completed" and code == 0:
        entry["status"], entry["error"] = "completed", None
        return
    entry["status"] = "failed"
    if summary and summary.get("status") == "failed":
        entry["error"] = summary.get("error") or f"lemurs fit failed (exit code {code})"
    elif code != 0:
        reason = failure_reason(Path(entry["log"]))
        entry["error"] = f"exit code {code}" + (f": {reason}" if reason else "")
    else:
        entry["error"] = f"lemurs fit exited 0 but wrote no completed summary.json in {entry['run_dir']}"


def _finished_line(done: int, total: int, entry: dict[str, Any]) -> str:
    if entry["status"] == "completed":
        best = entry["metrics"].get("best_val_loss")
        return f"[{done}/{total}] completed {entry['name']} (best val_loss {_format_metric(best)}, {entry['duration_s']:.0f} s)"
    return f"[{done}/{total}] FAILED {entry['name']}: {entry['error']} (log: {entry['log']})"


# --------------------------------------------------------------------------------------
# wandb sweep export
# --------------------------------------------------------------------------------------


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted leaf keys of a nested config (``{"model": {"lr": 1}}`` -> ``{"model.lr": 1}``)."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, dotted + "."))
        else:
            flat[dotted] = value
    return flat


def _overlapping(first: Iterable[str], second: Iterable[str]) -> list[str]:
    """Keys of ``first`` equal to, inside or above a key of ``second`` (order would matter)."""
    second = list(second)
    return sorted(
        {a for a in first for b in second if a == b or a.startswith(b + ".") or b.startswith(a + ".")}
    )


def _wandb_value(value: Any) -> Any:
    """A grid value as the wandb sweep config holds it.

    wandb's ``${args}`` renders a value with ``str()``; keep a value as it is when that text
    reads back (as YAML, like jsonargparse reads it) to the same value, else store the text
    ``lemurs fit`` expects (``None`` -> ``null``, a list holding ``None`` -> JSON).
    """
    if isinstance(value, bool):
        return value
    try:
        if yaml.safe_load(str(value)) == value:
            return value
    except yaml.YAMLError:
        pass
    return format_option_value(value)


def _portable(path: str | os.PathLike) -> str:
    """``path`` relative to the working directory when inside it (an exported sweep then works
    from any checkout's root), else absolute."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _run_config_files(spec: SweepSpec) -> tuple[list[str], dict[tuple[Any, ...], Path]]:
    """The axes a ``run_config`` template depends on and its file for each of their combinations."""
    grid = spec.grid or {}
    tied = [axis for axis in AXES if "{" + axis + "}" in (spec.run_config or "")]
    files = {}
    for combination in itertools.product(*(grid[axis] for axis in tied)):
        values = {**{a: grid[a][0] for a in AXES}, **dict(zip(tied, combination))}
        files[combination] = resolve_config_path(spec.run_config.format(**values), spec.path)  # type: ignore[union-attr]
    return tied, files


def export_wandb_sweep(
    spec: SweepSpec | str | os.PathLike,
    path: str | os.PathLike,
    *,
    plans: list[RunPlan] | None = None,
    sweep_dir: str | os.PathLike | None = None,
) -> Path:
    """Write the spec's grid as a wandb sweep config (``method: grid``) for ``wandb agent``.

    ``parameters`` holds one ``values`` list per grid axis — ``data.task``, ``model.backbone``,
    ``seed_everything`` and every grid override — and wandb's ``${args}`` turns a grid point
    into ``--data.task=flocking --seed_everything=1 --model.j_form=general ...``, dotted
    options that ``lemurs fit`` (LightningCLI) reads. The command reproduces the local run's
    order (configs, fixed overrides, then the grid values, which win)::

        ${env} ${interpreter} -m lemurs.cli fit --config BASE ... [--config RUN_CONFIG]
            --FIXED=VALUE ... ${args} --run_root DIR --wandb_mode=online

    A ``run_config`` template whose files differ only in the axes they are named after (the
    shipped ``configs/experiments/*.yaml`` differ only in ``data.task`` and
    ``model.backbone``) is passed once, before ``${args}``. Files that differ in more become a
    ``config`` parameter, one file per combination; then each file must set its own axes
    (``data.task`` ...), no grid override may touch what the files set, and the fixed
    overrides follow ``${args}`` (wandb does not promise the order of ``${args}``); all of it is
    checked and refused with a :class:`SweepSpecError` otherwise. Explicit ``runs`` are not part
    of a grid: they are left out with a warning and listed in the file's header comment.
    ``--wandb_mode=online`` is needed because ``lemurs fit`` logs offline by default, and a
    wandb agent is online by nature. Start it with::

        wandb sweep FILE                          # prints ENTITY/PROJECT/SWEEP_ID
        wandb agent ENTITY/PROJECT/SWEEP_ID       # on every machine, from the repository root

    Paths inside the working directory (run the export from the repository root) are written
    relative to it, so the file works in any checkout.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if spec.grid is None:
        raise SweepSpecError(f"sweep {spec.name!r} has no grid; a wandb grid sweep needs one (explicit runs cannot be exported)")
    if plans is None:
        plan_runs(spec)  # every config file exists
    sweep_dir = Path(sweep_dir) if sweep_dir is not None else Path("sweeps") / spec.name
    grid = spec.grid
    configs = [_portable(resolve_config_path(c, spec.path)) for c in spec.configs]
    fixed = [f"--{key}={format_option_value(value)}" for key, value in spec.overrides.items()]
    parameters: dict[str, dict[str, Any]] = {}
    fixed_after_args = False

    if spec.run_config:
        tied, files = _run_config_files(spec)
        contents = {combination: _flatten(yaml.safe_load(file.read_text()) or {}) for combination, file in files.items()}
        tied_options = {AXIS_OPTIONS[axis] for axis in tied}
        rest = [{k: v for k, v in content.items() if k not in tied_options} for content in contents.values()]
        if all(other == rest[0] for other in rest):
            configs.append(_portable(next(iter(files.values()))))  # one file stands for all of them
        else:
            for combination, content in contents.items():
                file = files[combination]
                for axis, value in zip(tied, combination):
                    option = AXIS_OPTIONS[axis]
                    written = content.get(option)
                    if axis in ("task", "backbone") and isinstance(written, str):
                        written = _canonical(axis, written, str(file))
                    if written != value:
                        raise SweepSpecError(
                            f"cannot export {spec.name!r} as a wandb grid: run_config {str(file)!r} must set "
                            f"{option}: {value} itself (it has {written!r}); a grid cannot tie a config file to a {axis}"
                        )
                clashes = _overlapping(spec.grid_overrides, content)
                if clashes:
                    raise SweepSpecError(
                        f"cannot export {spec.name!r} as a wandb grid: grid override(s) {clashes} touch options "
                        f"{str(file)!r} sets, and wandb may pass --config after them; move them to 'overrides'"
                    )
            clashes = _overlapping(spec.overrides, spec.grid_overrides)
            if clashes:
                raise SweepSpecError(
                    f"cannot export {spec.name!r} as a wandb grid: fixed overrides {clashes} overlap grid overrides"
                )
            parameters["config"] = {"values": [_portable(file) for file in files.values()]}
            grid = {axis: values for axis, values in grid.items() if axis not in tied}
            fixed_after_args = True
    for axis in AXES:
        if axis in grid:
            parameters[AXIS_OPTIONS[axis]] = {"values": list(grid[axis])}
    for key, values in spec.grid_overrides.items():
        parameters[key] = {"values": [_wandb_value(v) for v in values]}

    command: list[str] = ["${env}", "${interpreter}", "-m", "lemurs.cli", "fit"]
    for config in configs:
        command += ["--config", config]
    command += ["${args}", *fixed] if fixed_after_args else [*fixed, "${args}"]
    command += ["--run_root", _portable(sweep_dir / "runs"), "--wandb_mode=online"]

    document: dict[str, Any] = {
        "name": spec.name,
        "program": "lemurs/cli.py",
        "method": "grid",
        "metric": {"name": "val_loss", "goal": "minimize"},
        "parameters": parameters,
        "command": command,
    }
    if spec.description:
        document["description"] = spec.description
    runs = math.prod(len(p["values"]) for p in parameters.values())
    header = [
        f"# wandb sweep config exported by 'lemurs sweep --export-wandb' from {spec.path or spec.name}",
        f"# {runs} runs (method: grid). Start with 'wandb sweep THIS_FILE', then run",
        "# 'wandb agent ENTITY/PROJECT/SWEEP_ID' on each machine, from the repository root.",
        "# 'program' is informational: the command runs 'python -m lemurs.cli fit'.",
    ]
    if spec.runs:
        header.append(f"# left out ({len(spec.runs)} explicit run(s), not expressible in a grid):")
        header += [f"#   {json.dumps(run)}" for run in spec.runs]
        print(
            f"warning: {len(spec.runs)} explicit run(s) of {spec.name!r} are not part of the wandb grid and were left out",
            file=sys.stderr,
        )
    target = Path(path)
    atomic_write_text(target, "\n".join(header) + "\n" + yaml.safe_dump(document, sort_keys=False, default_flow_style=False))
    return target


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lemurs sweep",
        description="Run a grid of `lemurs fit` runs (tasks x backbones x seeds x overrides) from a sweep spec.",
        epilog="Example: lemurs sweep configs/sweeps/paper_comparison_cpu.yaml --jobs 2; "
        "then lemurs compare sweeps/paper_comparison_cpu",
    )
    parser.add_argument("spec", help="sweep spec YAML (see configs/sweeps/)")
    parser.add_argument("--sweep-dir", help="where runs, logs and the index go (default sweeps/<name>)")
    parser.add_argument("--jobs", type=int, help="parallel runs (default: the spec's 'jobs' or 1)")
    parser.add_argument("--launcher", choices=("local", "ray"), default="local", help="local processes or Ray tasks")
    parser.add_argument("--ray-address", help="address of an existing Ray cluster (default $RAY_ADDRESS or auto)")
    parser.add_argument("--ray-cpus-per-run", type=float, default=1.0, help="CPUs Ray reserves for each run")
    parser.add_argument("--dry-run", action="store_true", help="check every run's options as lemurs fit will, list the runs and their commands; run nothing")
    parser.add_argument("--rerun-failed", action="store_true", help="rerun runs that failed before")
    parser.add_argument("--export-wandb", metavar="FILE", help="write the grid as a wandb sweep config and exit")
    parser.add_argument("--only", metavar="NAME_GLOB", action="append", help="run only runs whose name matches (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``lemurs sweep``: exit 0 when every run completed, 1 when some failed or the sweep was
    interrupted (130 for Ctrl-C), 2 for a bad spec or launcher."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        result = run_sweep(
            args.spec,
            sweep_dir=args.sweep_dir,
            jobs=args.jobs,
            launcher=args.launcher,
            ray_address=args.ray_address,
            ray_cpus_per_run=args.ray_cpus_per_run,
            dry_run=args.dry_run,
            rerun_failed=args.rerun_failed,
            export_wandb=args.export_wandb,
            only=args.only,
            progress=not args.no_progress,
        )
    except (SweepSpecError, SweepError) as error:
        print(f"lemurs sweep: error: {error}", file=sys.stderr)
        return 2
    if result.exported is not None:
        print(f"wrote wandb sweep config {result.exported}; start it with: wandb sweep {result.exported}")
        return 0
    if result.dry_run:
        return 0
    counts = result.counts
    print(
        f"sweep {result.sweep_dir}: "
        + ", ".join(f"{counts[s]} {s}" for s in STATUSES if counts.get(s))
        + f"; index: {result.sweep_dir / 'index.json'}"
    )
    if result.interrupted:
        return 130
    return 1 if counts.get("failed") or counts.get("interrupted") else 0


if __name__ == "__main__":
    raise SystemExit(main())
