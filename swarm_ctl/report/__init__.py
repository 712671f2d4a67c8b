"""Run records, results directories, figures, sweeps and the judge (reproduces the paper's Figs. 3-8).

* :mod:`~swarm_ctl.report.record`      — :class:`RunRecord`, the common per-step record of one run.
* :mod:`~swarm_ctl.report.converters`  — records from the pure simulation and from agent step logs
  (+ the emulator's ground truth), with the true target projections.
* :mod:`~swarm_ctl.report.summary`     — the paper's metrics of a record and its ``summary.json``.
* :mod:`~swarm_ctl.report.results_dir` — ``runs/<stamp>/`` writing (``metrics.csv``, ``summary.json``, plots).
* :mod:`~swarm_ctl.report.terminal`    — the summary as text / rich tables, the live table.
* :mod:`~swarm_ctl.report.plots`       — matplotlib (Agg) figures: top view, camera views, error area,
  speeds, and the sweep figures (errors and view angles vs number of UAVs).
* :mod:`~swarm_ctl.report.sweep`       — N × seeds × target-motion sweeps through a pluggable runner
  (:class:`~swarm_ctl.report.sweep.SimRunner` = the pure simulation) on a process pool (or Ray / Dask);
  :mod:`~swarm_ctl.report.sweep_table` aggregates and writes them, :mod:`~swarm_ctl.report.sweep_cli`
  is their command line; :mod:`~swarm_ctl.report.emulated` the emulated runners.
* :mod:`~swarm_ctl.report.judge`       — the Follow-Me comparison from ground truth (pure);
  :mod:`~swarm_ctl.report.judge_recording` reads a recording into its track,
  :mod:`~swarm_ctl.report.judge_table` prints the result, :mod:`~swarm_ctl.report.judge_cli` the CLI;
  :mod:`~swarm_ctl.report.recorder` records the GCS link, :mod:`~swarm_ctl.report.truth` the emulator's truth.

This is an I/O layer: the metrics themselves come from :mod:`swarm_ctl.metrics`.
"""
