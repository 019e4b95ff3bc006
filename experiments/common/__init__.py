"""The helpers the experiment scripts share, one module per job (import each name from the module
that defines it; this file re-exports nothing):

* :mod:`experiments.common.paths`: the repository root, the interpreter, the default
  demonstrations, a method's config section;
* :mod:`experiments.common.jobs`: running the jobs (``haco_jax.sweep`` on Ray when it is installed,
  else one after another), the HACO / SAC-RS / BC / train / demos command builders and the
  ``--tiny`` flag sets of the smoke tests;
* :mod:`experiments.common.log`: each results folder's ``commands.md``;
* :mod:`experiments.common.tables`: run summaries, mean ± std over seeds (population std, ``n``
  beside it), markdown / JSON tables, a probe's report;
* :mod:`experiments.common.table1`: the rows of ``experiments/main.py``'s Table 1 (which runs, labels);
* :mod:`experiments.common.dagger`: the rounds of ``experiments/dagger_ceiling.py`` (collect,
  train, test, plot);
* :mod:`experiments.common.paper`: the paper's Table 1 and Table 2 numbers.
"""
