"""``lemurs sweep --export-wandb FILE``: a spec's grid as a wandb sweep config (``wandb agent``)."""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from lemurs.files import atomic_write_text
from lemurs.studies.sweep.errors import SweepSpecError
from lemurs.studies.sweep.plan import RunPlan, format_option_value, plan_runs, resolve_config_path
from lemurs.studies.sweep.spec import AXES, AXIS_OPTIONS, SweepSpec, canonical_name, load_spec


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
                        try:
                            written = canonical_name(axis, written)
                        except ValueError as error:
                            raise SweepSpecError(f"{file}: {error}") from None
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


__all__ = ["export_wandb_sweep"]
