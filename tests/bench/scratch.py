"""A benchmark's scratch directory (node logs, bags): removed when the benchmark succeeds.

A failed run keeps it and says where, and so does any run with
CVT_BENCH_KEEP=1 in the environment: its logs are what explains the figures.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

_made: list[Path] = []


def scratch_dir(prefix: str) -> Path:
    """A new temporary directory, for :func:`finish` to remove or keep."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    _made.append(path)
    return path


def finish(code: int) -> int:
    """Remove the scratch directories where ``code`` (the benchmark's exit status) is 0 and
    CVT_BENCH_KEEP is not set; else name them on stderr. Returns ``code``."""
    keep = code != 0 or os.environ.get("CVT_BENCH_KEEP", "") not in ("", "0")
    for path in _made:
        if keep:
            print(f"logs kept in {path}", file=sys.stderr)
        else:
            shutil.rmtree(path, ignore_errors=True)
    _made.clear()
    return code
