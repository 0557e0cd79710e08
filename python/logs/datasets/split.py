"""Choosing mapping (train) and query (test) frames of a dataset.

`select_split(dataset, *, train_every=None, train_count=None, train_list=None) -> (mapping, queries)`, both
lists of `Frame` sorted by name. At most one option may be given (else InputError).

- The POOL of candidate mapping frames is the dataset's official train split when it has one, else every
  frame not in its official test split (all frames when there is no split). Frames are taken in name order.
- No option: mapping = the whole pool (the official split, else all frames).
- `train_every=N`: mapping = pool frames whose position in the pool is a multiple of N (positions 0, N, 2N..).
  For the flat redkitchen data (pool = the 50 frames numbered 0, 20, 40, ...) N=1 keeps all 50.
- `train_count=N`: N frames spread evenly over the pool: positions floor(linspace(0, n-1, N) + 0.5) (round
  half up, so first and last pool frames are always kept and positions are distinct). E.g. redkitchen, N=10
  → frames 0, 100, 220, 320, 440, 540, 660, 760, 880, 980. N > pool size is an InputError.
- `train_list=FILE`: one frame name per line; blank lines and ``#`` comments (whole line or trailing) are
  ignored; a known image suffix is stripped (``frame-000020.color.jpg`` == ``frame-000020``). Any frame of the
  dataset may be listed (not only the pool); unknown names → InputError naming a few with their line numbers.
- Queries: the official test split when the dataset has one, else every frame not used for mapping. A frame
  is never both a mapping frame and a query (queries that were chosen for mapping are dropped).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DatasetError, InputError
from ..fileio import read_text
from .base import Dataset, Frame
from .images import strip_image_suffix


def read_name_list(path: Path) -> list[tuple[int, str]]:
    """(line number, name with image suffix stripped) of each entry of a name-list file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"name list not found: {path}")
    entries = []
    for lineno, line in enumerate(read_text(path, "name list").splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if text:
            entries.append((lineno, strip_image_suffix(text)))
    return entries


def _frames_named(dataset: Dataset, names: list[str], what: str) -> list[Frame]:
    by_name = dataset.by_name()
    missing = [n for n in names if n not in by_name]
    if missing:
        raise DatasetError(f"{dataset.root}: the {what} split names unknown frames, e.g. {missing[:3]}")
    return [by_name[n] for n in names]


def _positive_int(value: object, option: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{option} must be an integer >= 1, got {value!r}")
    return int(value)


def evenly_spaced_indices(n: int, count: int) -> list[int]:
    """`count` distinct indices spread over range(n): floor(linspace(0, n - 1, count) + 0.5)."""
    if not 1 <= count <= n:
        raise InputError(f"cannot pick {count} evenly spaced frames out of {n}")
    return [int(i) for i in np.floor(np.linspace(0.0, n - 1.0, count) + 0.5)]


def select_split(
    dataset: Dataset,
    *,
    train_every: int | None = None,
    train_count: int | None = None,
    train_list: Path | str | None = None,
) -> tuple[list[Frame], list[Frame]]:
    """(mapping frames, query frames) of `dataset`, each sorted by name; see the module doc for the rules."""
    given = [
        k
        for k, v in (("train_every", train_every), ("train_count", train_count), ("train_list", train_list))
        if v is not None
    ]
    if len(given) > 1:
        raise InputError(f"give at most one of train_every, train_count, train_list (got {', '.join(given)})")

    frames = sorted(dataset.frames, key=lambda f: f.name)
    test = (
        _frames_named(dataset, sorted(dataset.test_names), "test") if dataset.test_names is not None else None
    )
    if dataset.train_names is not None:
        pool = _frames_named(dataset, sorted(dataset.train_names), "train")
    elif test is not None:
        test_set = {f.name for f in test}
        pool = [f for f in frames if f.name not in test_set]
    else:
        pool = frames

    if train_every is not None:
        every = _positive_int(train_every, "train_every")
        mapping = pool[::every]
    elif train_count is not None:
        count = _positive_int(train_count, "train_count")
        if count > len(pool):
            raise InputError(f"train_count={count} but only {len(pool)} frames are available for mapping")
        mapping = [pool[i] for i in evenly_spaced_indices(len(pool), count)]
    elif train_list is not None:
        entries = read_name_list(Path(train_list))
        if not entries:
            raise InputError(f"{train_list}: the train list names no frame")
        by_name = dataset.by_name()
        unknown = [(lineno, name) for lineno, name in entries if name not in by_name]
        if unknown:
            shown = ", ".join(f"line {lineno}: {name!r}" for lineno, name in unknown[:5])
            examples = ", ".join(f.name for f in frames[:3])
            raise InputError(
                f"{train_list}: {len(unknown)} name(s) are not frames of the dataset ({shown}); "
                f"frame names look like: {examples}"
            )
        wanted = {name for _, name in entries}
        mapping = [f for f in frames if f.name in wanted]
    else:
        mapping = pool

    used = {f.name for f in mapping}
    queries = [f for f in (test if test is not None else frames) if f.name not in used]
    return mapping, queries
