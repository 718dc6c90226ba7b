"""Experiments: the run loop, sweeps, tuning studies and benchmarks, and the ``--set``
options registry they share."""
