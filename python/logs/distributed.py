"""Scale-out on Ray (the optional extra ``pip install '.[ray]'``): batch localization on actors that each hold
the map once, and Ray tasks for the per-image mapping stages and for the scenes of a benchmark
(`logs.benchmark`).

Only this module imports Ray, and only when a ``--ray`` option (or one of its functions) is used: the
single-machine path never imports it. Without Ray installed, ``--ray`` ends the command with one line saying
``pip install '.[ray]'`` (status 2), before any work.

Where it runs (``--ray [ADDRESS]``, `connect`): no address (or ``local``) starts a local Ray instance for the
run and stops it afterwards; ``auto`` joins the cluster this machine belongs to (``ray start --head`` or
``ray start --address ...`` ran here), ``HOST:PORT`` the cluster whose head listens there,
``ray://HOST:10001`` one through Ray Client. Every node needs the same logs build installed in the Python it
runs Ray with (a worker whose ``logs.__version__`` differs from the driver's is refused).

Batch localization (`localize_on_ray`, ``logs localize ... --ray``):
- ``--ray-workers N`` actors (`LocalizerWorker`), each with ``--ray-cpus-per-worker C`` CPUs (default 1; the
  default N fills the cluster); each loads the map once when it starts and runs the very code of the
  single-machine path per query (`Localizer.localize_frame`, the same `LocalizeConfig`). Its Rust core uses C
  threads (``RAYON_NUM_THREADS`` and ``OMP_NUM_THREADS`` = C in its runtime env; results do not depend on the
  thread count).
- The dispatcher keeps every ready actor busy with one query at a time (the next one is submitted as soon as
  its previous result arrives, so the batch balances itself), and hands each result to the same `ResultWriter`
  as the single-machine run, in the order they finish: the writer sorts, so the pose file and the diagnostics
  are the single-machine run's (apart from the timings) and are rewritten atomically as it does (and at the end).
- A worker that dies (its process or node lost: `RayActorError`, `WorkerCrashedError`, `ObjectLostError`) is
  replaced by a new actor, placed wherever Ray finds room, and its query goes back to the queue; results are
  keyed by query name, so each query is written exactly once. A query whose worker dies ``max_attempts``
  times is left out (the batch finishes the others, then stops with an error naming it; ``--resume`` retries
  it). An error of the query itself (e.g. an unreadable image) stops the batch as it does on one machine.
- Files (``--ray-files``): ``shared`` reads the map directory and the query images from their paths on every
  node (a file system every node mounts at the same path: NFS, a cluster file system, or one machine);
  ``ship`` packs the map's files once into Ray's object store (each actor unpacks them into a temp dir, loads
  the map and removes the copy) and sends each query's image (and depth, with ``--depth``) with its task, for
  clusters whose nodes do not see the driver's files; ``auto`` (default) asks every node whether it sees the
  map (same sizes, same ``map.json``) and the query files, and ships when one does not. With ``shared`` each
  actor still checks that its ``map.json`` is the driver's.

Mapping (`RayExecutor`, ``logs map ... --ray``): the per-image stages (SIFT extraction, the multi-view-stereo
sweeps) become one Ray task per image (`logs.executor`), reading the dataset from its path on every node;
training stays on the machine that runs the command. Ray retries a task whose worker dies.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import os
import shutil
import socket
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from logs.errors import InputError, LogsError
from logs.fileio import read_bytes
from logs.options import positive_int
from logs.status import STATUS_FAILED, STATUS_UNCERTAIN

if TYPE_CHECKING:
    from logs.datasets.base import Frame
    from logs.localize import LocalizeConfig, Localizer, QueryResult, ResultWriter

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = "pip install '.[ray]'"
LOCAL = "local"
FILE_MODES = ("auto", "shared", "ship")
MAX_ATTEMPTS = 3  # per query: how many times its worker may die before it is given up
MAP_JSON = "map.json"


# ----------------------------------------------------------------------------------------------------------
# Ray itself: imported here only, on demand
# ----------------------------------------------------------------------------------------------------------


def require_ray() -> Any:  # noqa: ANN401 - the ray module
    """The ``ray`` module; `InputError` (one line, status 2 in the CLI) when it is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def worker_env(cpus: int) -> dict[str, str]:
    """Environment of a Ray worker with ``cpus`` CPUs: the core's and OpenMP's thread counts, no progress bars
    (the driver shows the progress)."""
    return {"RAYON_NUM_THREADS": str(cpus), "OMP_NUM_THREADS": str(cpus), "TQDM_DISABLE": "1"}


@contextlib.contextmanager
def connect(address: str | None = LOCAL, *, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, connected for the block: ``None`` / ``"local"`` starts a local instance (``num_cpus``: its CPUs,
    default this machine's) and stops it afterwards; ``"auto"``, ``HOST:PORT`` or ``ray://HOST:PORT`` join an
    existing cluster (the driver disconnects afterwards; the cluster keeps running). When Ray is connected
    already (a program that called ``ray.init`` itself), that connection is used and left open."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    address = address or LOCAL
    try:
        if address == LOCAL:
            ray.init(address=LOCAL, num_cpus=num_cpus, include_dashboard=False)
        else:
            ray.init(address=address)
    except ConnectionError as err:
        hint = (
            " (is a cluster running on this machine? `ray start --head` starts one; --ray without an address "
            "starts a local instance)"
            if address == "auto"
            else ""
        )
        raise InputError(f"--ray {address}: cannot connect to a Ray cluster: {err}{hint}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _cause(err: BaseException) -> BaseException:
    """The exception a Ray task raised (for errors a user can cause: one line, as on one machine)."""
    cause = getattr(err, "cause", None)
    if isinstance(cause, (LogsError, OSError, MemoryError)):
        return cause
    return err


def _lost_worker_errors(ray: Any) -> tuple[type[BaseException], ...]:  # noqa: ANN401
    """Errors that mean the worker (process or node) went away, not that the query failed."""
    names = ("RayActorError", "WorkerCrashedError", "ObjectLostError", "NodeDiedError")
    return tuple(getattr(ray.exceptions, n) for n in names if hasattr(ray.exceptions, n))


def _unstartable_errors(ray: Any) -> tuple[type[BaseException], ...]:  # noqa: ANN401
    """Errors that mean no worker can start (its runtime env, or no node fits it)."""
    names = ("RuntimeEnvSetupError", "ActorUnschedulableError")
    return tuple(getattr(ray.exceptions, n) for n in names if hasattr(ray.exceptions, n))


def cluster_cpus(ray: Any) -> tuple[int, int]:  # noqa: ANN401
    """(CPUs of the cluster, CPUs of its largest node), from the nodes alive now."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    per_node = [int(n.get("Resources", {}).get("CPU", 0)) for n in nodes]
    return sum(per_node), max(per_node, default=0)


# ----------------------------------------------------------------------------------------------------------
# Files: the map packed for the object store, query files shipped with their task, the shared/ship choice
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapPack:
    """A map directory's files (relative path, bytes), to go through the object store once."""

    name: str
    files: list[tuple[str, bytes]]
    map_json_sha256: str

    @property
    def size(self) -> int:
        return sum(len(data) for _, data in self.files)


def map_files(map_dir: Path) -> list[Path]:
    """The regular files of a map directory, sorted (checkpoints excluded: a finished map has none)."""
    return sorted(
        p
        for p in Path(map_dir).rglob("*")
        if p.is_file() and "checkpoint" not in p.relative_to(map_dir).parts
    )


def pack_map(map_dir: Path) -> MapPack:
    map_dir = Path(map_dir)
    files = [(p.relative_to(map_dir).as_posix(), read_bytes(p, "map file")) for p in map_files(map_dir)]
    data = dict(files).get(MAP_JSON)
    if data is None:
        raise FileNotFoundError(f"{map_dir}: not a logs map directory (no {MAP_JSON})")
    return MapPack(map_dir.name, files, hashlib.sha256(data).hexdigest())


def unpack_map(pack: MapPack, folder: Path) -> Path:
    """Write the packed files under ``folder / pack.name``; returns that directory."""
    root = Path(folder) / pack.name
    for relative, data in pack.files:
        path = root / relative
        if ".." in Path(relative).parts or Path(relative).is_absolute():
            raise InputError(f"shipped map: bad file name {relative!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


def map_json_digest(map_dir: Path) -> str:
    return hashlib.sha256(read_bytes(Path(map_dir) / MAP_JSON, MAP_JSON)).hexdigest()


def query_paths(frame: Frame, use_depth: bool) -> list[Path]:
    """The files a query reads: its image, and its depth when refinement uses it."""
    paths = [Path(frame.image_path)]
    if use_depth and frame.depth_path is not None:
        paths.append(Path(frame.depth_path))
    return paths


def _missing_on_this_node(listing: list[tuple[str, int]], map_json: str, digest: str) -> str | None:
    """Runs on a node: None when every listed file is there with its size and map.json is the driver's,
    else what is not."""
    for path, size in listing:
        try:
            found = os.stat(path).st_size
        except OSError:
            return f"{socket.gethostname()} does not see {path}"
        if found != size:
            return f"{socket.gethostname()} has another {path} ({found} bytes, the driver's has {size})"
    try:
        with open(map_json, "rb") as f:
            if hashlib.sha256(f.read()).hexdigest() != digest:
                return f"{socket.gethostname()} has another {map_json}"
    except OSError:
        return f"{socket.gethostname()} cannot read {map_json}"
    return None


def choose_files(
    ray: Any,  # noqa: ANN401
    mode: str,
    map_dir: Path,
    frames: Sequence[Frame],
    use_depth: bool,
    cpus_per_worker: int,
) -> tuple[str, str]:
    """("shared" or "ship", why): ``mode`` itself unless "auto", which probes every node that can hold a
    worker (a zero-CPU task pinned to it) for the map's and the queries' files."""
    if mode not in FILE_MODES:
        raise InputError(f"--ray-files must be one of {', '.join(FILE_MODES)}, got {mode!r}")
    if mode != "auto":
        return mode, "chosen with --ray-files"
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    listing = [(str(p.resolve()), p.stat().st_size) for p in map_files(map_dir)]
    listing += [(str(p.resolve()), p.stat().st_size) for f in frames for p in query_paths(f, use_depth)]
    map_json = str((Path(map_dir) / MAP_JSON).resolve())
    digest = map_json_digest(map_dir)
    probe = ray.remote(num_cpus=0)(_missing_on_this_node)
    nodes = [
        n["NodeID"]
        for n in ray.nodes()
        if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) >= cpus_per_worker
    ]
    refs = [
        probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(
            listing, map_json, digest
        )
        for node in nodes
    ]
    missing = [m for m in ray.get(refs) if m is not None]
    if missing:
        return "ship", missing[0]
    return "shared", f"every node ({len(nodes)}) sees the map and the query files"


def ship_query_files(frame: Frame, use_depth: bool) -> dict[str, tuple[str, bytes]]:
    """The query's files for its task: {"image" | "depth": (file name, bytes)}."""
    out = {"image": (Path(frame.image_path).name, read_bytes(frame.image_path, "query image"))}
    if use_depth and frame.depth_path is not None:
        out["depth"] = (Path(frame.depth_path).name, read_bytes(frame.depth_path, "query depth"))
    return out


# ----------------------------------------------------------------------------------------------------------
# Batch localization on actors
# ----------------------------------------------------------------------------------------------------------


class LocalizerWorker:
    """A Ray actor's state: one `Localizer` (the map loaded once), localizing one query per call.

    ``source`` is the map's path (shared) or its `MapPack` (shipped; Ray resolves the object reference before
    ``__init__``). Errors a user can cause (a damaged map, a map.json other than the driver's) are kept and
    raised by `info`, so the driver reports them in one line instead of a dead actor."""

    def __init__(self, source: str | MapPack, config: LocalizeConfig, map_json_sha256: str) -> None:
        self.error: BaseException | None = None
        self.localizer: Localizer | None = None
        self.scratch = Path(tempfile.mkdtemp(prefix="logs-ray-query-"))
        try:
            self.localizer = self._load(source, config, map_json_sha256)
        except (LogsError, OSError, MemoryError) as err:
            self.error = err

    @staticmethod
    def _load(source: str | MapPack, config: LocalizeConfig, map_json_sha256: str) -> Localizer:
        from logs.localize import Localizer

        if isinstance(source, MapPack):
            folder = Path(tempfile.mkdtemp(prefix="logs-ray-map-"))
            try:  # every part is read when the Localizer is built: the copy can go right after
                return Localizer(unpack_map(source, folder), config)
            finally:
                shutil.rmtree(folder, ignore_errors=True)
        if map_json_digest(Path(source)) != map_json_sha256:
            raise InputError(
                f"{socket.gethostname()}: the map.json at {source} is not the driver's (another copy of the "
                "map?); use --ray-files ship"
            )
        return Localizer(Path(source), config)

    def info(self) -> dict:
        """Where this worker runs, and how many threads its core uses; raises the error of its start."""
        if self.error is not None:
            raise self.error
        from logs import __version__, _core

        return {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "threads": _core.num_threads(),
            "version": __version__,
        }

    def localize(self, frame: Frame, files: dict[str, tuple[str, bytes]] | None = None) -> QueryResult:
        """`Localizer.localize_frame` of one query; ``files``: its shipped image (and depth) bytes."""
        if self.error is not None:
            raise self.error
        assert self.localizer is not None
        if not files:
            return self.localizer.localize_frame(frame)
        written = {}
        try:
            for key, (name, data) in files.items():
                written[key] = self.scratch / name
                written[key].write_bytes(data)
            shipped = dataclasses.replace(
                frame, image_path=written["image"], depth_path=written.get("depth", frame.depth_path)
            )
            return self.localizer.localize_frame(shipped)
        finally:
            for path in written.values():
                path.unlink(missing_ok=True)


@dataclass
class RayOptions:
    """How `localize_on_ray` uses the cluster (see the module docstring)."""

    workers: int | None = None  # None: as many as the cluster's CPUs allow
    cpus_per_worker: int = 1
    files: str = "auto"  # "auto" | "shared" | "ship"
    max_attempts: int = MAX_ATTEMPTS


@dataclass
class RayRunStats:
    """What a `localize_on_ray` run did (for progress lines, tests and benchmarks)."""

    workers: int = 0
    files: str = ""
    files_reason: str = ""
    hosts: list[str] = dataclasses.field(default_factory=list)
    threads: list[int] = dataclasses.field(default_factory=list)
    queries: int = 0  # localized in this run
    replaced_workers: int = 0
    retried_queries: int = 0
    duplicates: int = 0  # results of a query that was written already (ignored)
    startup_s: float = 0.0  # until the first worker was ready
    wall_s: float = 0.0


def localize_on_ray(
    frames: Sequence[Frame],
    config: LocalizeConfig,
    writer: ResultWriter,
    map_dir: Path,
    options: RayOptions | None = None,
    *,
    worker_class: type = LocalizerWorker,
) -> RayRunStats:
    """Localize ``frames`` (those ``writer`` does not hold yet) on Ray actors, feeding each result to
    ``writer`` as it arrives; Ray must be connected (`connect`). See the module docstring."""
    ray = require_ray()
    if not ray.is_initialized():
        raise InputError("localize_on_ray needs a Ray connection: use logs.distributed.connect()")
    options = options or RayOptions()
    if options.cpus_per_worker < 1 or (options.workers is not None and options.workers < 1):
        raise InputError("--ray-workers and --ray-cpus-per-worker must be >= 1")
    from tqdm import tqdm

    started = time.perf_counter()
    stats = RayRunStats()
    lost = _lost_worker_errors(ray)
    todo: deque[Frame] = deque(f for f in frames if not writer.done(f.name))
    total_cpus, _ = cluster_cpus(ray)
    workers = options.workers or max(1, total_cpus // options.cpus_per_worker)
    workers = max(1, min(workers, len(todo))) if todo else 0
    if workers * options.cpus_per_worker > total_cpus:
        print(
            f"ray: note: {workers} workers x {options.cpus_per_worker} CPUs > the cluster's {total_cpus} "
            "CPUs; the others start when the cluster has room",
            file=sys.stderr,
        )
    stats.workers = workers
    if not todo:
        return stats
    use_depth = config.use_depth
    stats.files, stats.files_reason = choose_files(
        ray, options.files, Path(map_dir), list(todo), use_depth, options.cpus_per_worker
    )
    digest = map_json_digest(Path(map_dir))
    if stats.files == "ship":
        pack = pack_map(Path(map_dir))
        print(
            f"ray: shipping the map ({pack.size / 2**20:.1f} MiB) and each query's files through the object "
            f"store ({stats.files_reason})",
            file=sys.stderr,
        )
        source: Any = ray.put(pack)
    else:
        source = str(Path(map_dir).resolve())
        print(
            f"ray: workers read the map and the queries from their paths ({stats.files_reason})",
            file=sys.stderr,
        )
    actor_class = ray.remote(worker_class).options(
        num_cpus=options.cpus_per_worker,
        max_restarts=0,
        max_task_retries=0,
        runtime_env={"env_vars": worker_env(options.cpus_per_worker)},
    )
    replacements_left = options.max_attempts * workers
    actors: dict[int, Any] = {}  # slot -> actor handle
    pending: dict[Any, tuple[int, Frame | None]] = {}  # object ref -> (slot, query or None for `info`)
    attempts: dict[str, int] = {}
    abandoned: list[str] = []

    def start(slot: int) -> None:
        actors[slot] = actor_class.remote(source, config, digest)
        pending[actors[slot].info.remote()] = (slot, None)

    def submit(slot: int) -> None:
        if todo:
            frame = todo.popleft()
            files = ship_query_files(frame, use_depth) if stats.files == "ship" else None
            pending[actors[slot].localize.remote(frame, files)] = (slot, frame)

    counts = {STATUS_UNCERTAIN: 0, STATUS_FAILED: 0}
    done_before = len(frames) - len(todo)
    bar = tqdm(total=len(frames), initial=done_before, desc="localize (ray)", unit="query")
    try:
        for slot in range(workers):
            start(slot)
        waited_since = time.perf_counter()
        while todo or any(frame is not None for _, frame in pending.values()):
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=60.0)
            if not ready:
                if not stats.hosts and time.perf_counter() - waited_since > 60.0:
                    print(
                        "ray: still waiting for a worker to start (each needs "
                        f"{options.cpus_per_worker} CPU(s) and loads the map)",
                        file=sys.stderr,
                    )
                    waited_since = time.perf_counter()
                continue
            ref = ready[0]
            slot, frame = pending.pop(ref)
            try:
                value = ray.get(ref)
            except lost:
                ray.kill(actors[slot], no_restart=True)
                if frame is not None:
                    attempts[frame.name] = attempts.get(frame.name, 0) + 1
                    if attempts[frame.name] < options.max_attempts:
                        todo.appendleft(frame)  # next in line, on whichever worker is free first
                        stats.retried_queries += 1
                    else:
                        abandoned.append(frame.name)
                if replacements_left <= 0:
                    del actors[slot]
                    if not actors:
                        raise LogsError(
                            f"every Ray worker died ({stats.replaced_workers} replaced); {len(todo)} queries "
                            f"are left: the pose file holds the finished ones, --resume continues"
                        ) from None
                    continue
                replacements_left -= 1
                stats.replaced_workers += 1
                bar.set_postfix(counts, workers=len(stats.hosts), replaced=stats.replaced_workers)
                start(slot)  # Ray places the new actor wherever there is room
                continue
            except ray.exceptions.RayTaskError as err:
                raise _cause(err) from None
            except _unstartable_errors(ray) as err:
                raise LogsError(f"Ray cannot start a worker: {err}") from None
            if frame is None:  # a worker is ready
                if value["version"] != _version():
                    raise LogsError(
                        f"ray: the worker on {value['host']} runs logs {value['version']}, this is "
                        f"{_version()}: install the same logs on every node"
                    )
                if not stats.hosts:
                    stats.startup_s = time.perf_counter() - started
                stats.hosts.append(value["host"])
                stats.threads.append(value["threads"])
                submit(slot)
                bar.set_postfix(counts, workers=len(stats.hosts))
                continue
            submit(slot)  # keep the worker busy before writing
            if writer.done(frame.name):
                stats.duplicates += 1
                continue
            writer.add(value)
            stats.queries += 1
            if value.status in counts:
                counts[value.status] += 1
            bar.update(1)
            bar.set_postfix(counts, workers=len(stats.hosts), replaced=stats.replaced_workers)
    finally:
        bar.close()
        writer.flush()  # the results the writer has not rewritten yet (it waits as the batch grows)
        for actor in actors.values():
            with contextlib.suppress(Exception):
                ray.kill(actor, no_restart=True)
    stats.wall_s = time.perf_counter() - started
    if abandoned:
        raise LogsError(
            f"{len(abandoned)} queries were not localized: their Ray worker died {options.max_attempts} "
            f"times on each ({', '.join(abandoned[:5])}); the others are written, --resume retries these"
        )
    return stats


def _version() -> str:
    from logs import __version__

    return __version__


def add_ray_option(parser: argparse.ArgumentParser | argparse._ArgumentGroup, help: str) -> None:
    """``--ray [ADDRESS]`` (no ADDRESS: `LOCAL`, a local Ray instance), as every command spells it."""
    parser.add_argument("--ray", nargs="?", const=LOCAL, metavar="ADDRESS", help=help)


def add_localize_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(f"Ray (many machines; needs {INSTALL_HINT})")
    add_ray_option(
        group,
        "spread the queries over Ray actors: no ADDRESS starts a local Ray instance, `auto` or "
        "HOST:PORT (or ray://HOST:PORT) joins a running cluster; give it after the map directory",
    )
    group.add_argument(
        "--ray-workers", type=positive_int, help="actors, each holding the map (default: fill the cluster)"
    )
    group.add_argument(
        "--ray-cpus-per-worker",
        type=positive_int,
        default=1,
        help="CPUs (core threads) per actor (default 1)",
    )
    group.add_argument(
        "--ray-files",
        choices=FILE_MODES,
        default="auto",
        help="shared: every node reads the map and queries from their paths; ship: send them through Ray's "
        "object store; auto (default): shared when every node sees them",
    )


def localize_with_args(
    args: argparse.Namespace, localizer: Localizer, frames: Sequence[Frame], writer: ResultWriter
) -> RayRunStats:
    """`logs localize --ray`: connect, localize on actors, print what ran where."""
    options = RayOptions(
        workers=args.ray_workers, cpus_per_worker=args.ray_cpus_per_worker, files=args.ray_files
    )
    local_cpus = None
    if args.ray == LOCAL and args.ray_workers is not None:  # a local instance holds the workers asked for
        local_cpus = max(os.cpu_count() or 1, args.ray_workers * args.ray_cpus_per_worker)
    with connect(args.ray, num_cpus=local_cpus):
        stats = localize_on_ray(frames, localizer.config, writer, localizer.map_dir, options)
    if stats.hosts:
        print(
            # A worker that starts after the others have done every query takes none: say so.
            f"ray: {stats.queries} queries on {len(stats.hosts)} of {stats.workers} workers "
            f"({len(set(stats.hosts))} node(s), "
            f"{options.cpus_per_worker} CPU / {max(stats.threads)} core thread(s) each, files {stats.files}) "
            f"in {stats.wall_s:.1f} s; {stats.replaced_workers} workers replaced, {stats.retried_queries} "
            "queries retried"
        )
    return stats


# ----------------------------------------------------------------------------------------------------------
# Tasks: per-image stages of one map, one scene each of a benchmark
# ----------------------------------------------------------------------------------------------------------


def _apply(fn: Callable[[T], R], item: T) -> R:
    return fn(item)


def run_tasks(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    num_cpus: int | Sequence[int] = 1,
    desc: str = "ray",
    max_retries: int = 2,
) -> Iterator[tuple[int, R]]:
    """``(index, fn(items[index]))`` as the Ray tasks finish (one task per item, with ``num_cpus`` CPUs each,
    or per item, the core's threads set to match); Ray retries a task whose worker dies ``max_retries``
    times. Ray must be connected. An error of a task stops the run (its cause re-raised: one line for a
    user's error) and cancels the tasks still running."""
    ray = require_ray()
    cpus = [num_cpus] * len(items) if isinstance(num_cpus, int) else list(num_cpus)
    remote = ray.remote(_apply)
    fn_ref = ray.put(fn)
    refs = {
        remote.options(
            name=desc, num_cpus=c, max_retries=max_retries, runtime_env={"env_vars": worker_env(c)}
        ).remote(fn_ref, item): i
        for i, (item, c) in enumerate(zip(items, cpus, strict=True))
    }
    from tqdm import tqdm

    left = list(refs)
    try:
        with tqdm(total=len(refs), desc=f"{desc} (ray)", leave=False) as bar:
            while left:
                ready, left = ray.wait(left, num_returns=1)
                try:
                    value = ray.get(ready[0])
                except ray.exceptions.RayTaskError as err:
                    raise _cause(err) from None
                except _lost_worker_errors(ray) as err:
                    raise LogsError(
                        f"{desc}: a Ray worker died {max_retries + 1} times on one item ({err})"
                    ) from None
                bar.update(1)
                yield refs[ready[0]], value
    finally:
        for ref in left:  # on an error (or when the caller stops early) nothing keeps running
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)


class RayExecutor:
    """A `logs.executor.Executor` running each item as a Ray task of ``num_cpus`` CPUs (results in item
    order). Ray must be connected while it is called."""

    def __init__(self, num_cpus: int = 1) -> None:
        self.num_cpus = num_cpus

    def __call__(self, fn: Callable[[T], R], items: Sequence[T], *, desc: str) -> list[R]:
        out: list[Any] = [None] * len(items)
        for i, value in run_tasks(fn, items, num_cpus=self.num_cpus, desc=desc):
            out[i] = value
        return out


def add_map_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(f"Ray (many machines; needs {INSTALL_HINT})")
    add_ray_option(
        group,
        "run the per-image stages (SIFT, multi-view stereo) as Ray tasks; training stays here. No "
        "ADDRESS starts a local Ray instance, `auto` or HOST:PORT joins a running cluster (the dataset "
        "must be at the same path on every node)",
    )
    group.add_argument(
        "--ray-cpus-per-task", type=positive_int, default=1, help="CPUs per per-image task (default 1)"
    )


@contextlib.contextmanager
def map_executor(args: argparse.Namespace) -> Iterator[RayExecutor | None]:
    """`logs map`: a `RayExecutor` on the cluster of ``--ray`` for the block, or None without ``--ray``."""
    if getattr(args, "ray", None) is None:
        yield None
        return
    with connect(args.ray):
        yield RayExecutor(args.ray_cpus_per_task)
