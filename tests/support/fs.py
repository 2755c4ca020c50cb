"""Helpers for file-system faults in tests (no tests here): a read-only directory, a size limit."""

from __future__ import annotations

import contextlib
import os
import resource
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path


@contextlib.contextmanager
def read_only_dir(path: Path) -> Iterator[Path]:
    """`path` (a directory) made read-only for the block: for root a read-only bind mount (a
    read-only file system: root ignores permissions), otherwise mode 0555."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)
        return
    subprocess.run(["mount", "--bind", str(path), str(path)], check=True)
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(path)], check=True)
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=True)


def file_size_limit(limit_bytes: int) -> Callable[[], None]:
    """A `preexec_fn` limiting the files a process writes to `limit_bytes` (writes beyond it
    fail with EFBIG, as on a full disk: Python ignores SIGXFSZ)."""

    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply
