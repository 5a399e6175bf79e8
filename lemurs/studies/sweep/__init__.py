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

The package, one module per part:

- :mod:`~lemurs.studies.sweep.spec`: the typed spec (:class:`SpecFile`) and :func:`load_spec`;
- :mod:`~lemurs.studies.sweep.plan`: the grid's runs (:func:`expand_runs`, :func:`plan_runs`),
  their names and ``lemurs fit`` arguments, checked as ``lemurs fit`` checks them;
- :mod:`~lemurs.studies.sweep.index`: the sweep directory (:func:`load_index`,
  :func:`read_summary`, the lock);
- :mod:`~lemurs.studies.sweep.actions`: what an invocation does with each run;
- :mod:`~lemurs.studies.sweep.launch`: local processes and Ray tasks;
- :mod:`~lemurs.studies.sweep.runner`: :func:`run_sweep` (the verb);
- :mod:`~lemurs.studies.sweep.export`: :func:`export_wandb_sweep`;
- :mod:`~lemurs.studies.sweep.cli`: ``lemurs sweep`` (:func:`main`).
"""


from lemurs.studies.sweep.cli import build_parser, main
from lemurs.studies.sweep.errors import SweepError, SweepSpecError
from lemurs.studies.sweep.export import export_wandb_sweep
from lemurs.studies.sweep.index import load_index, read_summary
from lemurs.studies.sweep.plan import RunPlan, check_plans, expand_runs, format_option_value, plan_runs, run_name
from lemurs.studies.sweep.runner import SweepResult, run_sweep
from lemurs.studies.sweep.spec import SpecFile, SweepSpec, load_spec

__all__ = [
    "RunPlan",
    "SpecFile",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "SweepSpecError",
    "build_parser",
    "check_plans",
    "expand_runs",
    "export_wandb_sweep",
    "format_option_value",
    "load_index",
    "load_spec",
    "main",
    "plan_runs",
    "read_summary",
    "run_name",
    "run_sweep",
]
