"""Sweeps of training runs on Ray, and the paper's tables and figures from their results (issues 7, 17).

One module per concept, each importing only those above it:

- :mod:`deep.sweep.config`   read a sweep file (TOML/YAML) and expand its grids into run records;
- :mod:`deep.sweep.runfns`   what a run function is, and the project's (``deep.train``, ``deep.decomposition``);
- :mod:`deep.sweep.state`    the run folders' records and each run's state;
- :mod:`deep.sweep.worker`   one attempt of one run, in a Ray worker;
- :mod:`deep.sweep.cluster`  Ray: a local Ray, or a cluster by address, and their authentication;
- :mod:`deep.sweep.runner`   the driver: a sweep as Ray tasks, each run in its own folder, resumable, retries capped;
- :mod:`deep.sweep.estimate` the cost in CPU-hours from a throughput (``benchmarks/bench_deep.py``);
- :mod:`deep.sweep.results`, :mod:`deep.sweep.tables`, :mod:`deep.sweep.figures`, :mod:`deep.sweep.report`
  the report: loading, statistics and Table 1, figures, writing;
- :mod:`deep.sweep.cli`      the ``are-ref sweep`` and ``are-ref report`` subcommands (a thin layer);
- :mod:`deep.sweep.testing`  cheap synthetic run functions, for tests and trying the machinery.

See ``docs/sweeps.md``. Ray is imported only when a sweep runs; reports need numpy and matplotlib only.
"""

from deep.sweep.config import RunSpec, SweepConfig, load_config, parse_config

__all__ = ["RunSpec", "SweepConfig", "load_config", "parse_config"]
