"""Moved to :mod:`platoon.sweep.report`; this name stays until ``platoon/report.py`` (being
moved to ``platoon/analysis/`` on another branch) imports the new one."""

from platoon.sweep.report import write_sweep_report

__all__ = ["write_sweep_report"]
