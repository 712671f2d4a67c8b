"""Run records, results directories, figures and sweeps (reproduces the paper's Figs. 3-8).

* :mod:`swarm_ctl.report.runs`  — :class:`RunRecord` (the common per-step record of one run), the
  converters from the pure simulation and from agent step logs, ``runs/<stamp>/`` writing
  (``metrics.csv``, ``summary.json``, plots) and :func:`demo_summary_text`.
* :mod:`swarm_ctl.report.plots` — matplotlib (Agg) figures: top view, camera views, error area,
  speeds, and the sweep figures (errors and view angles vs number of UAVs).
* :mod:`swarm_ctl.report.sweep` — N × seeds × target-motion sweeps through a pluggable runner on a
  process pool (or Ray / Dask when given an address).

This is an I/O layer: the metrics themselves come from :mod:`swarm_ctl.metrics`.
"""
