"""Shared pieces of the reliability tests: an allocation guard.

Every fuzz test here asserts one of two outcomes: success with a valid result,
or the project's documented error (a ``TomdError`` subclass) whose message
names the file involved. ``bounded`` adds the third property the issue asks
for, no allocation sized by untrusted input: inside the block the process's
address space may grow by at most 256 MiB (``RLIMIT_AS`` above the current
``VmSize``), so a 4-byte length field of 2^32-1 that something trusts fails
its allocation with ``MemoryError``, which the guard reports as a test failure.
(``tracemalloc`` sees the same but makes bag fuzzing four times slower.)
"""

from __future__ import annotations

import resource
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

#: Growth of the address space allowed while handling one small fuzzed input.
FUZZ_ALLOC_LIMIT = 256 << 20


def _vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


@contextmanager
def _bounded(limit: int = FUZZ_ALLOC_LIMIT) -> Iterator[None]:
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = _vm_size() + limit
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    except MemoryError as err:
        raise AssertionError(
            f"an allocation of more than {limit} bytes while handling a small input"
        ) from err
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.fixture
def bounded() -> Callable[..., Any]:
    """``with bounded(): ...`` fails if the block grows the address space by > 256 MiB."""
    return _bounded
