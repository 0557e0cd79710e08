"""How a per-item stage runs its items: the `Executor` hook of the stages that do the same work for every
image independently (SIFT extraction in `logs.sfm.extract_features`, the plane sweeps of `logs.depth_prior`).

An executor is called as ``executor(fn, items, desc=...)`` and returns ``[fn(item) for item in items]``, in
the order of ``items``; ``desc`` names the stage for its progress display. `serial` is that plain loop (with a
progress bar); `logs.distributed.RayExecutor` runs each item as a Ray task. Stages called without an executor
keep their own loop, so the single-machine path is the code it always was. ``fn`` must be picklable (a
module-level function, or a `functools.partial` of one) and so must the items and the results, for executors
that run them elsewhere.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    def __call__(self, fn: Callable[[T], R], items: Sequence[T], *, desc: str) -> list[R]: ...


def serial(fn: Callable[[T], R], items: Sequence[T], *, desc: str) -> list[R]:
    """``[fn(item) for item in items]`` in this process, with a progress bar."""
    return [fn(item) for item in tqdm(items, desc=desc, leave=False)]
