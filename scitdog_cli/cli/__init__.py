"""The ``scitdog`` command line: :mod:`~scitdog_cli.cli.group` (the group and its lazy command
table), :mod:`~scitdog_cli.cli.common` (what the commands share) and one module per command
family (run, listing, stability, analysis, speed, study, hw, identify, project, export, ablation).
"""
from __future__ import annotations

from .common import CompileNotice, plan_runs
from .group import COMMANDS, main, run_main

__all__ = ["COMMANDS", "CompileNotice", "main", "plan_runs", "run_main"]
