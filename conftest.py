"""Suite-wide pytest hooks: print each notebook's execution time after an nbval run."""

from __future__ import annotations

from collections import defaultdict

NOTEBOOK_BUDGET_S = 180.0
_notebook_seconds: dict[str, float] = defaultdict(float)


def pytest_runtest_logreport(report):
    path = report.nodeid.split("::")[0]
    if path.endswith(".ipynb"):
        _notebook_seconds[path] += report.duration


def _machine() -> str:
    """The CPU and the arithmetic the notebooks ran with: a time means something only beside them."""
    import os

    from rlcourse.blocks.claims import cpu_name

    return f"{cpu_name()}, {os.cpu_count()} cores, torch kernels: {os.environ.get('ATEN_CPU_CAPABILITY', 'native')}"


def pytest_terminal_summary(terminalreporter):
    if not _notebook_seconds:
        return
    tr = terminalreporter
    tr.section(f"notebook execution times on {_machine()}")
    for path, seconds in sorted(_notebook_seconds.items(), key=lambda kv: -kv[1]):
        flag = "  OVER BUDGET" if seconds > NOTEBOOK_BUDGET_S else ""
        tr.write_line(f"{seconds:7.1f} s  {path}{flag}")
    tr.write_line(f"{sum(_notebook_seconds.values()):7.1f} s  in all (budget {NOTEBOOK_BUDGET_S:.0f} s each)")
