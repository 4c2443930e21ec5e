"""The experiments layer: the paper's Section V studies as resumable grids of jobs.

Imports run one way (CLI -> experiments -> pipeline -> core); nothing in the core imports this
package.  Inside it, the studies import the shared modules, never each other:

* :mod:`~gaac.experiments.grid` -- the grid runner, its cache, :class:`~gaac.experiments.grid.GridOptions` and the one seed-list grammar;
* :mod:`~gaac.experiments.jobs` -- what every study's jobs share (config, resumable run,
  online summary, the ablation variants' names);
* :mod:`~gaac.experiments.stats`, :mod:`~gaac.experiments.figures` -- statistics and plots;
* studies: :mod:`~gaac.experiments.ablate` (ablations, eta sweep, episode mix),
  :mod:`~gaac.experiments.compare` (GAAC vs the SB3 baselines),
  :mod:`~gaac.experiments.collector_study` (SB3 learners as GAAC's collectors);
* :mod:`~gaac.experiments.baselines` -- training the baselines, with exact checkpoints
  (:mod:`~gaac.stage1.sb3_resume`, which stage 1's SB3 collectors share);
* :mod:`~gaac.experiments.report` -- any folder of results as Markdown and HTML;
  :mod:`~gaac.experiments.run_report` -- one run folder as a self-contained report.html (its
  figures: :mod:`~gaac.experiments.report_figures`).

The benchmark studies (``benchmarks/run.py``) are built on these grids; they are not shipped.
"""
