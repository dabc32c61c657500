"""The benchmarks and the experiments run on them.

The registry of domains (:mod:`~precondrl.experiments.registry`), training and evaluation
(:mod:`~precondrl.experiments.runs`), the tables and the report of their results
(:mod:`~precondrl.experiments.tables`, :mod:`~precondrl.experiments.report`) and whole suites of cells
(:mod:`~precondrl.experiments.reproduce`).
"""
