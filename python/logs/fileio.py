"""Files in and out: the one place that reads text, writes outputs and decides what may be replaced.

Contract:
- **Reading text** (`read_text`, `read_json`): UTF-8 (a BOM is accepted); a missing file raises
  `FileNotFoundError`, a folder, an unreadable file, bad encoding (with the line of the first bad byte) or bad
  JSON raise `InputError` naming the file.
- **Writing files** (`write_bytes`, `write_text`, `write_json`, `atomic_path`): a temp file in the destination
  folder, flushed and fsynced, then renamed over the destination, so a reader sees the old file or the new one,
  never half of one. The new file gets the mode an ordinary ``open(path, "w")`` would give: the replaced file's
  mode, else ``0o666`` minus the umask. Any `OSError` becomes an `OutputError` naming the file.
- **What may be replaced.** An existing file is only replaced when logs wrote it: every file written here is
  recorded (name and SHA-256) in the folder's `REGISTRY` file, and a file whose content is not the recorded
  one (the user's file, or ours edited since) is refused with `OutputError`; an empty file holds nothing and may
  be replaced; files inside a directory output belong to it (its marker covers them). Directory outputs
  (`OutputDir`: map, report, demo folders) are built as ``DIR.partial`` with a `MARKER` naming their kind
  and renamed into place; an existing ``DIR`` is only replaced when it is an empty folder or carries the
  marker of the same kind.
- **Checks before the work** (`check_output_file`, `check_distinct`): the destination folder exists and a file
  can be created in it (a real probe, so read-only file systems are caught even as root), the destination is not
  a folder and may be replaced, outputs are distinct and none of them is an input.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from logs.errors import InputError, MapFormatError, OutputError

REGISTRY = ".logs-outputs"  # per folder: {file name: sha256} of the files logs wrote there
MARKER = ".logs-output"  # inside a directory output: {"kind": ...}
PARTIAL_SUFFIX = ".partial"
WRITTEN_BY = "logs"


# ----------------------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------------------


def read_bytes(path: str | os.PathLike[str], what: str = "file") -> bytes:
    """The bytes of a file; missing → FileNotFoundError, folder or unreadable → InputError (naming it)."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a {what}") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read the {what} ({err.strerror or err})") from None


def read_text(path: str | os.PathLike[str], what: str = "text file") -> str:
    """A UTF-8 text file (BOM accepted); bad encoding raises InputError with the line of the first bad byte."""
    data = read_bytes(path, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise InputError(
            f"{path}: the {what} is not UTF-8 text (byte 0x{data[err.start]:02x} on line {line})"
        ) from None


def read_json(path: str | os.PathLike[str], what: str = "JSON file") -> object:
    """Parse a UTF-8 JSON file; malformed JSON raises InputError with the line and column."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(
            f"{path}:{err.lineno}: the {what} is not valid JSON ({err.msg}, column {err.colno})"
        ) from None
    except RecursionError:
        raise InputError(f"{path}: the {what} is nested too deeply") from None


def read_npz(path: str | os.PathLike[str], keys: Sequence[str], what: str) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of a map's ``.npz`` file (no pickles); missing file → FileNotFoundError, an
    unreadable archive or a missing array → `MapFormatError` naming the file and the ``what``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in keys if k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise MapFormatError(f"{path}: damaged {what} ({err})") from None
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise MapFormatError(f"{path}: damaged {what} (no array {missing[0]!r})")
    return arrays


# ----------------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------------


def _umask() -> int:
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)  # no way to read it without setting it elsewhere
    os.umask(mask)
    return mask


def new_file_mode(path: Path) -> int:
    """The mode ``open(path, "w")`` would leave: the existing file's, else 0o666 minus the umask."""
    with contextlib.suppress(OSError):
        return path.stat().st_mode & 0o7777
    return 0o666 & ~_umask()


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, registry: bool = False) -> Iterator[Path]:
    """A temp path beside ``path`` to write to (by any writer: numpy, the Rust core, ...); on success it is
    fsynced and renamed over ``path`` (and recorded in the folder's registry), on error it is removed.
    ``registry`` is for writing the registry itself (logs' own file by its name: not checked, not recorded)."""
    path = Path(path)
    if not registry:
        check_replaceable(path)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise OutputError(f"{path}: cannot write here ({err.strerror or err})") from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, new_file_mode(path))
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({err.strerror or err})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if not registry:
        _register(path)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see the module docstring)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` as UTF-8 with ``\\n`` line ends, atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write a uint8 / uint16 image ([H, W] grey or [H, W, 3] RGB) as a PNG, atomically."""
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"PNG images must be uint8 or uint16, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim != 2:
        raise InputError(f"PNG images must be [H, W] or [H, W, 3], got shape {image.shape}")
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise OutputError(f"{path}: PNG encoding failed")
    write_bytes(path, encoded.tobytes())


def write_json(path: str | os.PathLike[str], data: object) -> None:
    """Write ``data`` as indented JSON (no NaN or infinity), atomically."""
    try:
        text = json.dumps(data, indent=2, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise OutputError(f"{path}: cannot write this as JSON ({err})") from None
    write_text(path, text + "\n")


# ----------------------------------------------------------------------------------------------------------
# What logs wrote: the per-folder registry
# ----------------------------------------------------------------------------------------------------------


def _digest(path: Path) -> str | None:
    h = hashlib.sha256()
    try:
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def _read_registry(folder: Path) -> dict[str, str]:
    with contextlib.suppress(OSError, ValueError, UnicodeDecodeError):
        data = json.loads((folder / REGISTRY).read_text(encoding="utf-8"))
        files = data.get("files") if isinstance(data, dict) else None
        if isinstance(files, dict):
            return {str(k): str(v) for k, v in files.items()}
    return {}


def in_directory_output(path: Path) -> bool:
    """``path`` lies in a folder that logs made as a directory output (a map, report or demo folder)."""
    return any((folder / MARKER).is_file() for folder in Path(os.path.abspath(path)).parents)


def _register(path: Path) -> None:
    folder = path.parent
    if in_directory_output(path):  # its marker covers its files
        return
    files = _read_registry(folder)
    digest = _digest(path)
    if digest is None:
        return
    files[path.name] = digest
    files = {name: d for name, d in files.items() if (folder / name).is_file()}  # forget removed files
    data = json.dumps({"written_by": WRITTEN_BY, "files": dict(sorted(files.items()))}, indent=1)
    with contextlib.suppress(OutputError):  # without a registry entry the file is only harder to replace
        with atomic_path(folder / REGISTRY, registry=True) as tmp:
            tmp.write_text(data + "\n", encoding="utf-8")


def written_by_logs(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is a file whose content is what logs last wrote there (see `REGISTRY`)."""
    path = Path(path)
    recorded = _read_registry(path.parent).get(path.name)
    return recorded is not None and recorded == _digest(path)


def check_replaceable(path: Path, flag: str | None = None) -> None:
    """OutputError unless ``path`` is absent, an empty file, or a file logs wrote (unchanged since)."""
    where = f"{flag} {path}" if flag else str(path)
    if path.is_dir():
        raise OutputError(f"{where}: is a folder, expected a file name")
    if not (path.exists() or path.is_symlink()):
        return
    if path.is_symlink() or not path.is_file():
        raise OutputError(f"{where}: exists and is not a regular file; logs will not replace it")
    if path.stat().st_size == 0 or written_by_logs(path) or in_directory_output(path):
        return
    raise OutputError(
        f"{where}: exists and was not written by logs (or was changed since); "
        "logs only replaces its own outputs: move it away or choose another name"
    )


def check_output_file(path: str | os.PathLike[str], flag: str) -> Path:
    """Before any work: ``path``'s folder exists and is writable, and ``path`` may be replaced."""
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise OutputError(f"{flag} {path}: the folder {folder} {what}")
    check_replaceable(path, flag)
    probe_writable(folder, f"{flag} {path}")
    return path


def probe_writable(folder: Path, what: str) -> None:
    """OutputError unless a file can really be created in ``folder`` (permissions and read-only mounts)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".logs-probe-", dir=folder)
    except OSError as err:
        raise OutputError(f"{what}: cannot write in {folder} ({err.strerror or err})") from None
    os.close(fd)
    os.unlink(name)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def is_inside(path: Path, folder: Path) -> bool:
    """``path`` is ``folder`` or lies under it (after resolving links)."""
    try:
        return path.resolve().is_relative_to(folder.resolve())
    except OSError:
        return False


def check_distinct(
    outputs: Mapping[str, str | os.PathLike[str] | None],
    inputs: Mapping[str, str | os.PathLike[str] | None] | None = None,
    input_dirs: Mapping[str, str | os.PathLike[str] | None] | None = None,
) -> None:
    """InputError when two outputs are the same file, an output is an input file, or an output lies inside an
    input folder (e.g. the map). Keys name the options (``--out``), values are paths or None (not given)."""
    given = [(flag, Path(p)) for flag, p in outputs.items() if p is not None]
    for i, (flag_a, a) in enumerate(given):
        for flag_b, b in given[i + 1 :]:
            if _same(a, b):
                raise InputError(f"{flag_a} and {flag_b} are the same file ({a}); give each its own")
    for flag, out in given:
        for what, src in (inputs or {}).items():
            if src is not None and _same(out, Path(src)):
                raise InputError(f"{flag} {out} is the {what}: an output must not overwrite an input")
        for what, folder in (input_dirs or {}).items():
            if folder is not None and is_inside(out, Path(folder)):
                raise InputError(f"{flag} {out} is inside the {what} {folder}: write it elsewhere")


# ----------------------------------------------------------------------------------------------------------
# Memory
# ----------------------------------------------------------------------------------------------------------

# What one rendered pixel costs, all buffers together: the core's colour, depth, occupancy, transmittance and
# contributor count (28 bytes), their numpy copies (20) and the float temporaries of writing a PNG (about 40).
RENDER_BYTES_PER_PIXEL = 96
# A loaded Gaussian map takes about its binary PLY's size; projecting it for a render about as much again.
MAP_BYTES_PER_FILE_BYTE = 2


def available_memory() -> int | None:
    """Bytes the system can still give this process (Linux ``MemAvailable``), or None when unknown."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return None


def check_memory(needed: int, what: str) -> None:
    """InputError when ``needed`` bytes exceed the memory available (refused up front instead of an abort)."""
    available = available_memory()
    if available is not None and needed > available:
        raise InputError(
            f"{what} needs about {needed / 2**30:.1f} GiB of memory, {available / 2**30:.1f} GiB are available"
        )


# ----------------------------------------------------------------------------------------------------------
# Directory outputs
# ----------------------------------------------------------------------------------------------------------


def directory_kind(path: str | os.PathLike[str]) -> str | None:
    """The kind recorded in a directory output's `MARKER`, or None."""
    with contextlib.suppress(OSError, ValueError, UnicodeDecodeError):
        data = json.loads((Path(path) / MARKER).read_text(encoding="utf-8"))
        if (
            isinstance(data, dict)
            and data.get("written_by") == WRITTEN_BY
            and isinstance(data.get("kind"), str)
        ):
            return data["kind"]
    return None


def _is_empty_dir(path: Path) -> bool:
    try:
        return path.is_dir() and not any(path.iterdir())
    except OSError:
        return False


class OutputDir:
    """A directory output of one ``kind`` ("map", "report", "demo"), built in ``DIR.partial`` and renamed.

    `check()` refuses, before any work, a ``DIR`` that is a file or a non-empty folder of another kind (and a
    ``DIR.partial`` that logs did not make); `open()` creates (or, with ``resume``, reuses) the partial folder;
    `commit()` moves it into place, replacing an old output of the same kind only after the new one is
    complete. ``recognise(path)`` may accept older outputs written before markers existed.
    """

    def __init__(
        self, path: str | os.PathLike[str], kind: str, flag: str = "--out", recognise: object = None
    ) -> None:
        self.path = Path(path)
        self.kind = kind
        self.flag = flag
        self.partial = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self._recognise = recognise

    def is_ours(self, path: Path) -> bool:
        return directory_kind(path) == self.kind or bool(self._recognise and self._recognise(path))

    def check(self) -> None:
        where = f"{self.flag} {self.path}"
        if self.path.name in ("", ".", ".."):
            raise OutputError(f"{where}: give the output folder a name of its own")
        if self.path.is_symlink() or (self.path.exists() and not self.path.is_dir()):
            raise OutputError(f"{where}: exists and is not a folder; logs will not replace it")
        if self.path.is_dir() and not _is_empty_dir(self.path) and not self.is_ours(self.path):
            raise OutputError(
                f"{where}: exists and is not a {self.kind} folder written by logs; logs only replaces its own "
                "outputs: choose a new folder name (or an empty folder)"
            )
        if self.partial.exists() and not (
            self.partial.is_dir()
            and (directory_kind(self.partial) == self.kind or _is_empty_dir(self.partial))
        ):
            raise OutputError(f"{where}: {self.partial} exists and was not made by logs; move it away first")
        parent = self.path.parent
        if not parent.is_dir():
            raise OutputError(f"{where}: the folder {parent} does not exist")
        probe_writable(parent, where)

    def open(self, resume: bool = False) -> Path:
        """Create ``DIR.partial`` (a leftover one is removed unless ``resume``); returns it."""
        self.check()
        try:
            if self.partial.exists() and not resume:
                shutil.rmtree(self.partial)
            self._mark(self.partial)
        except OSError as err:
            raise OutputError(f"{self.flag} {self.partial}: cannot create ({err.strerror or err})") from None
        return self.partial

    def _mark(self, folder: Path) -> None:
        folder.mkdir(exist_ok=True)
        marker = folder / MARKER
        if not marker.exists():
            marker.write_text(json.dumps({"written_by": WRITTEN_BY, "kind": self.kind}) + "\n")

    def open_in_place(self) -> Path:
        """Use ``DIR`` itself (no partial folder): for outputs rebuilt piece by piece, like the demo's."""
        self.check()
        try:
            self._mark(self.path)
        except OSError as err:
            raise OutputError(f"{self.flag} {self.path}: cannot create ({err.strerror or err})") from None
        return self.path

    def commit(self) -> Path:
        """Move the complete partial folder to ``DIR``; an old output there is removed only afterwards."""
        old = None
        try:
            if self.path.exists():
                if not (self.is_ours(self.path) or _is_empty_dir(self.path)):  # changed since `check`
                    raise OutputError(
                        f"{self.flag} {self.path}: is no longer a {self.kind} folder; not replaced"
                    )
                old = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.old-", dir=self.path.parent))
                os.rename(self.path, old / self.path.name)
            os.rename(self.partial, self.path)
            _fsync_dir(self.path.parent)
        except OSError as err:
            if old is not None and not self.path.exists():
                with contextlib.suppress(OSError):
                    os.rename(old / self.path.name, self.path)
            raise OutputError(
                f"{self.flag} {self.path}: cannot move the finished output in place ({err})"
            ) from None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        """Remove the partial folder (only if it is ours)."""
        if directory_kind(self.partial) == self.kind:
            shutil.rmtree(self.partial, ignore_errors=True)
