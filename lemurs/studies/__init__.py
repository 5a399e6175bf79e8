"""The studies: what is built on the core to run and read experiments.

- :mod:`lemurs.studies.sweep`: grids of ``lemurs fit`` runs (``lemurs sweep``);
- :mod:`lemurs.studies.compare`: their learning curves and tables (``lemurs compare``);
- :mod:`lemurs.studies.evaluate`: closed-loop evaluation over team sizes (``lemurs evaluate``,
  its command line in :mod:`lemurs.studies.evaluate_cli`), with its inputs, report and pictures;
- :mod:`lemurs.studies.metrics` and :mod:`lemurs.studies.metric_table`: the metric functions
  and the one table of metrics that the evaluation, its report and the scalability study read;
- :mod:`lemurs.studies.scalability`: every run of a sweep evaluated over team sizes;
- :mod:`lemurs.studies.figures` (with :mod:`lemurs.studies.panel_views`): the pictures;
- :mod:`lemurs.studies.tables`: the markdown tables of the reports and benchmarks.

The core (head, energy, neighbourhoods, operators, registry, deployment, checkpoints,
losses) never imports this package.
"""
