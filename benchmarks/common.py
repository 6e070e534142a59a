"""Shared by the benchmark scripts (run as `python benchmarks/NAME.py`, so this is importable)."""

from __future__ import annotations

import json
import resource
from pathlib import Path


def write_report(path: str | Path, report: dict) -> None:
    """Add the process's peak RSS (MB) to ``report``, write it as JSON and say so."""
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(report, indent=1) + "\n")
    print(f"peak RSS {report['peak_rss_mb']:.0f} MB; wrote {path}")
