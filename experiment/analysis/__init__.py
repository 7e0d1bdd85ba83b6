"""The analysis of the behavioural experiment: session folders → the paper's figures and tests.

    from experiment.analysis import analyse, load_sessions
    report = analyse("sessions/", "report/", run_dir="runs/zoo")   # report.html, report.md, ...
    ds, problems = load_sessions("sessions/")                    # validated trials, column-wise

Modules: ``schema`` (the trials.csv contract), ``load`` (reading and validation), ``stats``
(scipy.stats wrappers), ``results`` (the paper's tables and tests), ``figures``, ``paper`` (the
paper's reported values), ``training`` (run folder), ``report`` (``analyse`` and the writers),
``cli`` (``python -m experiment analyse``).
"""

from __future__ import annotations

import importlib

_WHERE = {
    "AnalysisError": "experiment.analysis.load", "Dataset": "experiment.analysis.load",
    "Design": "experiment.analysis.load", "Problem": "experiment.analysis.load",
    "load_sessions": "experiment.analysis.load",
    "Report": "experiment.analysis.report", "analyse": "experiment.analysis.report",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):  # lazy (PEP 562): `analyse --help` does not load scipy/matplotlib
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'experiment.analysis' has no attribute {name!r}")
