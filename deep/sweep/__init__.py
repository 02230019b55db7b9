"""Sweeps of training runs on Ray, and the paper's tables and figures from their results (issue 7).

- :mod:`deep.sweep.config`   read a sweep file (TOML/YAML) and expand its grids into run records;
- :mod:`deep.sweep.runner`   run them as Ray tasks, each into its own folder, resumable, with a retry cap;
- :mod:`deep.sweep.runfns`   the run functions: ``deep.train`` (the default) and ``deep.decomposition``;
- :mod:`deep.sweep.estimate` their cost in CPU-hours from a throughput (``benchmarks/bench_deep.py``);
- :mod:`deep.sweep.report`   Table 1, the learning curves, the ablation, noise-scaling and decomposition figures;
- :mod:`deep.sweep.cli`      the ``are-ref sweep`` and ``are-ref report`` subcommands (a thin layer);
- :mod:`deep.sweep.testing`  cheap synthetic run functions, for tests and trying the machinery.

See ``docs/sweeps.md``. Ray is imported only when a sweep runs; reports need numpy and matplotlib only.
"""

from deep.sweep.config import RunSpec, SweepConfig, load_config, parse_config

__all__ = ["RunSpec", "SweepConfig", "load_config", "parse_config"]
