"""The sweep behind ``sweep.py`` / ``run_all.sh``: the paper's grid run as trainer processes.

One concern a module, in the order a sweep goes through them:

* :mod:`harness.sweep.grid` -- the runs of the grid (:class:`~harness.sweep.grid.RunSpec`);
* :mod:`harness.sweep.jobs` -- a run directory's state, the process records and their outcome;
* :mod:`harness.sweep.plan` -- which runs are skipped, resumed or started, and the commands;
* :mod:`harness.sweep.checks` -- what refuses a sweep before anything starts;
* :mod:`harness.sweep.local` and :mod:`harness.sweep.ray_tasks` -- the two runners, each
  process in its own working directory;
* :mod:`harness.sweep.report` -- the status lines, the summary table and
  ``sweep_summary.json``;
* :mod:`harness.sweep.command` -- the command line that ties them together.
"""
