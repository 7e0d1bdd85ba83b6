"""The analysis's result types: ``Table`` (one result table, written as CSV and shown in the
report) and ``Results`` (every table and test of a report)."""

from __future__ import annotations

from dataclasses import dataclass, field

from experiment.analysis import stats


@dataclass
class Table:
    """A result table: written as CSV, shown in the report."""

    name: str  # file stem, e.g. "tests_within"
    title: str
    columns: list[str]
    rows: list[list]
    note: str = ""
    show: list[str] | None = None  # columns shown in the report (all when None)

    @classmethod
    def from_tests(cls, name: str, title: str, tests: list[stats.TestResult], note: str = "",
                   show: list[str] | None = None) -> Table:
        cols = stats.TEST_COLUMNS
        return cls(name, title, cols, [[getattr(t, c) for c in cols] for t in tests], note, show)

    def records(self) -> list[dict]:
        return [dict(zip(self.columns, row, strict=True)) for row in self.rows]


@dataclass
class Results:
    tables: dict[str, Table] = field(default_factory=dict)
    tests: dict[str, list[stats.TestResult]] = field(default_factory=dict)

    def add(self, table: Table) -> Table:
        self.tables[table.name] = table
        return table


TEST_SHOW = ["comparison", "measure", "n", "n_units", "n_partial", "statistic", "z",
             "z_directed", "p_two_sided", "p_one_sided", "one_sided", "effect", "median_a",
             "median_b", "note"]
