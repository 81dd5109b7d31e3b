"""The comparison suite behind ``varipole compare``: variable poles against the classic controllers.

Everything the suite runs is data:

* :data:`SUITE_TRAJECTORIES`, four desired paths (:class:`SuiteTrajectory`);
  a scenario TOML adds more (:meth:`SuiteTrajectory.from_scenario`);
* :data:`CONDITIONS`, six worlds (:class:`Condition`): the paper's ideal one
  and the 50 Hz digital loop with one real-robot effect added at a time;
* the controllers of :func:`varipole.baselines.baseline_suite`, tuned by its
  rules (``initial`` and ``mean``), the paper's law and, on request, the
  NMPC (:data:`CONTROLLERS`);

on both models. :func:`run_suite` runs every combination (in worker
processes) and returns one :class:`RunResult` per run with the metrics of
:func:`settle_time`, :func:`error_after`, :func:`effort` and
:func:`step_times`; :func:`write_compare` writes ``compare.csv``,
``compare.md`` and ``compare.json`` into a folder atomically. The metric
definitions are those of the README section "Comparison with classic
controllers".

The package holds one job per module: :mod:`.suite` (what runs: paths,
conditions, controllers and their tuning), :mod:`.metrics`, :mod:`.run`
(one run and the whole suite in worker processes) and :mod:`.report` (the
files).
"""

from __future__ import annotations

from .metrics import METRICS, SETTLE_TOLERANCE, effort, error_after, peak_effort, settle_time, step_times
from .report import CSV_COLUMNS, csv_text, markdown, write_compare
from .run import RunResult, Suite, run_suite, select
from .suite import (
                    CONDITIONS,
                    CONTROLLERS,
                    MODELS,
                    NOISE_SEED,
                    ON_REQUEST,
                    SUITE_TRAJECTORIES,
                    VARIANTS,
                    Condition,
                    SuiteTrajectory,
)

__all__ = [
    "SETTLE_TOLERANCE",
    "NOISE_SEED",
    "MODELS",
    "CONTROLLERS",
    "ON_REQUEST",
    "VARIANTS",
    "SuiteTrajectory",
    "SUITE_TRAJECTORIES",
    "Condition",
    "CONDITIONS",
    "RunResult",
    "Suite",
    "settle_time",
    "error_after",
    "effort",
    "peak_effort",
    "step_times",
    "select",
    "run_suite",
    "METRICS",
    "CSV_COLUMNS",
    "csv_text",
    "markdown",
    "write_compare",
]
