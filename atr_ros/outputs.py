"""Output files and folders the tools write: put in place only when complete.

Stdlib only, importable from every layer (the simulator, the bag tools, the baselines, the
command-line tools).
"""
from __future__ import annotations

import os
import shutil
import tempfile


def publish_dir(tmp: str, target: str) -> None:
    """Move a finished output folder into place; an existing folder at `target` is replaced only
    now, so a failed run never leaves a partial folder behind."""
    if os.path.isdir(target):
        old = tempfile.mkdtemp(prefix=".old-", dir=os.path.dirname(os.path.abspath(target)))
        os.rmdir(old)
        os.rename(target, old)
        os.rename(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    elif os.path.exists(target):
        raise ValueError(f"{target}: exists and is not a folder")
    else:
        os.rename(tmp, target)
