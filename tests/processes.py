"""Process checks shared by the tests of the local backend, its fork server
and the lifeline (tests/test_backend_local.py, test_local_fork.py,
test_lifeline.py)."""

from __future__ import annotations

from pathlib import Path


def alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")
