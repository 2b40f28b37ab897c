"""What the experiments share: a record of the code that produced their numbers, and
writing outputs atomically (with `clothjax.drape.atomic_path`)."""

from __future__ import annotations

import datetime
import hashlib
import subprocess
from pathlib import Path

import clothjax as cj
import fitting
from clothjax.drape import atomic_path


def source_fingerprint() -> dict:
    """What produced the numbers: git HEAD, a hash of the (possibly uncommitted) clothjax
    and fitting sources, and the time."""
    digest = hashlib.sha256()
    for package in (cj, fitting):
        for path in sorted(Path(package.__file__).parent.glob("*.py")):
            digest.update(path.name.encode() + path.read_bytes())
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(cj.__file__).parent,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        head = "unknown"
    return {"git_head": head, "sources_sha256": digest.hexdigest()[:16],
            "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def write_text(path: Path, text: str) -> None:
    """Write `text` to `path` under a temporary name, then rename it onto `path`."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text)
