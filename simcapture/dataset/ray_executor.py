"""The Ray executor: the dataset job's samples as Ray tasks on a cluster (or a local Ray).

Scheduling
    Each sample is one Ray task (``num_cpus`` = render threads, default 1), so any free CPU of any
    node takes the next sample; at most ``2 x workers`` are submitted at once (``workers``: the
    cluster's CPUs unless given; more than the cluster has only queues, it never blocks). A worker
    process keeps its renderers loaded between the tasks it runs (:func:`worker.get_renderer`).

Faults
    A sample whose worker process or node is lost (``kill -9``, OOM kill, preemption, a dead raylet)
    is submitted again, up to ``retries`` times (default :data:`DEFAULT_RETRIES`); only the samples
    in flight on the lost worker are redone, and a sample is written atomically, so a retry can never
    leave half a sample. Each record says how many ``attempts`` it took and why the earlier ones were
    lost (``retries``). A sample lost more often becomes a ``failed`` record (``--retry-failed``
    redoes it). Errors that would repeat on every try stop the job at once with what is missing
    where: the package (or a dependency) not importable on a node, a ``runtime_env`` that cannot be
    set up, a renderer that cannot be created (:class:`WorkerEnvironmentError`).

No hangs
    The driver waits with a timeout; when no sample has started or finished for ``stall_s`` seconds
    a watchdog reports what is queued, waiting for a CPU and running, and the cluster's free CPUs
    (and stops the job after ``stall_abort_s``, when given). The progress callback gets the counts.

Inputs
    Nothing on a node depends on the driver's paths. The source image bytes go into the object
    store once per sample run (content-addressed by sha256: duplicates share one object, released
    when no submitted sample needs it), and so do the scene file, its includes and buffers
    (:func:`simcapture.render.params.scene_files`; once per job), which a node unpacks into its temp
    folder. Lenses are presets built by the package's code: a node needs the package
    (``pip install simcapture[ray]``, or a ``runtime_env``), nothing else.

Output
    Shared file system: a node that sees ``OUT`` (it reads the driver's probe file
    ``OUT/samples/.tmp-probe-<job>``) renders straight into ``OUT/samples/.tmp-<id>-...`` and the
    driver commits it with one rename (the job's atomic commit). No shared file system: the node
    renders into its temp folder and streams the files back in chunks of :data:`CHUNK_BYTES`, at most
    :data:`BACKPRESSURE` unread chunks per sample; the driver writes each chunk into
    ``OUT/samples/.tmp-<id>-...`` as it arrives and checks the files' sha256 before the commit.
    Object-store use on the head node is bounded by the samples in flight (``2 x workers``): their
    source images, the scene once, and per sample at most one chunk being read (plus, when the head
    node renders too, its own unread chunks: ``BACKPRESSURE x CHUNK_BYTES`` = 16 MiB per sample).

Clean-up
    A task removes its temporary folder when it ends or fails. What a killed worker process left
    (its pid is gone), and the folders of jobs none of whose worker processes on the node lives, are
    removed by the next task on that node, and at the start of a job on every live node; at its end
    a job removes its own folder on every live node (a dead node's: at its next task).
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

from .worker import TMP_PREFIX, FatalOutputError, RendererSetupError, init_worker, run_sample

__all__ = ["CHUNK_BYTES", "BACKPRESSURE", "DEFAULT_RETRIES", "DEFAULT_STALL_S", "ClusterError",
           "WorkerEnvironmentError", "connect", "run_ray", "work_root", "remove_stale_work", "classify_error"]

#: Size of one streamed piece of a sample's file (no shared file system).
CHUNK_BYTES = 8 << 20
#: Unread streamed pieces a task may have before it waits for the driver.
BACKPRESSURE = 2
#: Resubmissions of a sample whose worker or node was lost.
DEFAULT_RETRIES = 3
#: Seconds without a sample starting or finishing before the watchdog reports.
DEFAULT_STALL_S = 300.0
#: Folder of the tasks' temporary sample folders and scene copies, in each node's temp folder.
WORK_DIR_NAME = "simcapture-work"
_PROBE = TMP_PREFIX + "probe-"
_LIVE = ".live-"


class ClusterError(RuntimeError):
    """Ray cannot be started or the cluster cannot be joined (bad address, authentication, no ray)."""


class WorkerEnvironmentError(RuntimeError):
    """A node cannot run samples, and would fail the same way on every retry (missing package or
    dependency, a runtime_env that cannot be set up): the job stops with what is missing where."""


# ------------------------------------------------------------------------------------------------
# start-up
# ------------------------------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
    except ImportError:
        raise ClusterError("--executor ray needs the 'ray' package: pip install 'simcapture[ray]'") from None
    return ray


def connect(address: str | None, workers: int | None, runtime_env: dict | None = None,
            notify: Callable[[str], None] | None = None) -> bool:
    """Start or join Ray; returns whether this call did (and so should shut it down).

    ``address``: ``None`` or ``"local"`` start a local Ray with ``workers`` CPUs (default: the
    cores), even when a cluster runs on this machine; ``None`` with ``RAY_ADDRESS`` set joins that
    address instead (said through ``notify``); ``"auto"`` joins the cluster running here;
    ``HOST:PORT`` (or ``ray://...``) joins that one. An already initialised Ray is used as it is.
    Any failure is one :class:`ClusterError` line.
    """
    ray = _import_ray()
    if ray.is_initialized():
        return False
    if not address and os.environ.get("RAY_ADDRESS"):
        address = os.environ["RAY_ADDRESS"]
        if notify:
            notify(f"ray: joining RAY_ADDRESS={address} (unset it, or pass --address local, for a local Ray)")
    kwargs: dict = {"log_to_driver": False}
    if runtime_env:
        kwargs["runtime_env"] = runtime_env
    local = address in (None, "", "local")
    if local:
        from .executors import default_workers

        kwargs.update(num_cpus=workers or default_workers(), include_dashboard=False)
    target = "local" if local else address
    try:
        ray.init(address=target, **kwargs)
    except Exception as exc:  # ray raises ConnectionError, ValueError, RuntimeError, TimeoutError ...
        raise ClusterError(_init_error(target, exc)) from None
    return True


def _init_error(target: str, exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [""])[0]
    what = "cannot start a local Ray" if target == "local" else f"cannot join the Ray cluster at {target!r}"
    msg = f"{what}: {type(exc).__name__}: {text}"
    if target != "local" and os.environ.get("RAY_AUTH_MODE", "").lower() != "token":
        msg += ("; if the cluster uses token authentication, set RAY_AUTH_MODE=token (and RAY_AUTH_TOKEN, "
                "or the cluster's token in ~/.ray/auth_token) for this command (README, 'Ray')")
    return msg


# ------------------------------------------------------------------------------------------------
# node side
# ------------------------------------------------------------------------------------------------
_NODE: dict = {"job": None, "sees_out": {}}


def work_root() -> Path:
    """This node's folder of temporary sample folders and scene copies."""
    return Path(tempfile.gettempdir()) / WORK_DIR_NAME


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner_tag() -> str:
    """``<pid>@<host>``: ends the names of what a worker process keeps in a job folder."""
    return f"{os.getpid()}@{os.uname().nodename}"


def _dead_owner(name: str) -> bool:
    """Whether ``name`` (``...-<pid>@<host>``) belongs to a process of this host that is gone."""
    pid, _, host = name.rsplit("-", 1)[-1].partition("@")
    return pid.isdigit() and host == os.uname().nodename and not _pid_alive(int(pid))


def _mark_live(job_dir: Path) -> None:
    """Say that this worker process works for the job (its folder is not stale while it lives)."""
    job_dir.mkdir(parents=True, exist_ok=True)
    (job_dir / f"{_LIVE}{_owner_tag()}").touch()


def remove_stale_work(root: Path, keep_job: str | None = None, remove_job: str | None = None) -> int:
    """Remove what dead or finished jobs left in ``root`` (a node's :func:`work_root`): everything of
    ``remove_job``; temporary folders and scene copies being written whose worker process
    (``...-<pid>@<host>``) is gone; and the folder of any job but ``keep_job`` when no process of
    this host that worked for it lives. Returns the number of things removed."""
    n = 0
    try:
        jobs = [p for p in root.iterdir() if p.is_dir()]
    except OSError:
        return 0
    for job in jobs:
        if job.name == remove_job:
            shutil.rmtree(job, ignore_errors=True)
            n += 1
            continue
        live = False
        owned = [p for p in job.glob("*") if p.name.startswith((TMP_PREFIX, _LIVE))] + list((job / "inputs").glob("*.part-*"))
        for p in owned:
            if _dead_owner(p.name):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                n += 1
            else:
                live = True
        if job.name != keep_job and not live:
            shutil.rmtree(job, ignore_errors=True)
            n += 1
    return n


def _unpack_scene(bundle: dict, job_dir: Path) -> str:
    """This node's copy of a shipped scene (``job_dir/inputs/<sha>/``): written once per node and job."""
    folder = job_dir / "inputs" / bundle["sha256"][:20]
    scene = folder / bundle["scene"]
    if scene.is_file():
        return str(scene)
    part = folder.with_name(f"{folder.name}.part-{uuid.uuid4().hex[:6]}-{_owner_tag()}")
    try:
        for rel, data in bundle["files"].items():
            (part / rel).parent.mkdir(parents=True, exist_ok=True)
            (part / rel).write_bytes(data)
        try:
            os.rename(part, folder)
        except OSError:
            if not scene.is_file():      # not another worker of this node that was quicker
                raise
    except OSError as exc:
        from .worker import fatal_output_error

        raise fatal_output_error(exc, f"cannot unpack the scene into {str(folder)!r} on node {os.uname().nodename}") from None
    finally:
        shutil.rmtree(part, ignore_errors=True)
    return str(scene)


def _sees_out(probe: dict) -> bool:
    """Whether this node sees the driver's OUT (a shared file system): it reads the probe's token."""
    cache = _NODE["sees_out"]
    if probe["path"] not in cache:
        try:
            cache[probe["path"]] = Path(probe["path"]).read_text() == probe["token"]
        except OSError:
            cache[probe["path"]] = False
    return cache[probe["path"]]


def render_sample(task: dict, source_data: bytes | None, scene_bundle: dict | None):
    """The Ray task (a streaming generator): ``{"kind": "start"}``, then the result of
    :func:`worker.run_sample` (``{"kind": "result", ...}``), then, when the files are not on a shared
    file system, their bytes in order as pieces of at most :data:`CHUNK_BYTES`."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    worker = f"{os.uname().nodename}:{os.getpid()}@{node[:8]}"
    yield {"kind": "start", "worker": worker}
    if _NODE["job"] != task["job"]:      # a new job in this worker process: fresh renderers
        init_worker(task["threads"])
        _NODE.update(job=task["job"], sees_out={})
    root = work_root()
    job_dir = root / task["job"]
    _mark_live(job_dir)
    remove_stale_work(root, keep_job=task["job"])
    direct = _sees_out(task["probe"])
    t = dict(task, worker=worker, source_data=source_data, tmp_suffix=f"-{_owner_tag()}")
    tmp = None
    try:
        if scene_bundle is not None:
            t["scene_local"] = _unpack_scene(scene_bundle, job_dir)
        if not direct:
            t.update(staging=str(job_dir), final=task["staging"])
        res = run_sample(t)
        tmp = None if direct or not res.get("tmp_dir") else Path(res["tmp_dir"])
        if tmp is None:
            yield dict(res, kind="result", shipped=False)
            return
        yield dict(res, kind="result", shipped=True, tmp_dir=None)
        for name in res["files"]:
            with open(tmp / name, "rb") as fh:
                for chunk in iter(lambda: fh.read(task["chunk_bytes"]), b""):
                    yield chunk
    except FatalOutputError as exc:
        yield {"kind": "result", "sample_id": task["sample_id"], "status": "fatal", "error": f"{exc} (on {worker})",
               "errno": exc.errno}
    except RendererSetupError as exc:
        yield {"kind": "result", "sample_id": task["sample_id"], "status": "setup_error", "error": f"{exc} (on {worker})"}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def clean_node(remove_job: str | None) -> int:
    """A task pinned to one node: :func:`remove_stale_work` there."""
    return remove_stale_work(work_root(), remove_job=remove_job)


# ------------------------------------------------------------------------------------------------
# driver side
# ------------------------------------------------------------------------------------------------
def classify_error(exc: BaseException) -> str:
    """``"repeat"`` for an error every retry would hit (an import error, a runtime_env or scheduling
    that cannot work), ``"task"`` for an exception of the sample's own code, ``"lost"`` for a lost
    worker, node or object (retry)."""
    ray = _import_ray()
    exc_types = ray.exceptions
    text = f"{type(exc).__name__}: {exc}"
    seen, e = set(), exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, ImportError):
            return "repeat"
        e = getattr(e, "cause", None) or e.__cause__
    if any(s in text for s in ("ModuleNotFoundError", "ImportError", "No module named")):
        return "repeat"
    repeat = tuple(getattr(exc_types, n) for n in ("RuntimeEnvSetupError", "TaskUnschedulableError")
                   if hasattr(exc_types, n))
    if isinstance(exc, repeat):
        return "repeat"
    if isinstance(exc, exc_types.RayTaskError) and not isinstance(exc, exc_types.TaskCancelledError):
        return "task"
    return "lost"


def _first_line(exc: BaseException) -> str:
    """``Type: message`` in one line (a task's error: the last line of its remote traceback)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    remote = isinstance(exc, _import_ray().exceptions.RayTaskError)
    return f"{type(exc).__name__}: {(lines[-1] if remote else lines[0]) if lines else ''}"


class _Inputs:
    """What tasks need from the driver's disk, in the object store: source bytes by sha256 (shared by
    the submitted samples that use them) and each scene's files (for the job)."""

    def __init__(self, ray, ship_scenes: bool):
        self.ray = ray
        self.ship_scenes = ship_scenes
        self.sources: dict[str, list] = {}     # sha256 -> [ref, users]
        self.scenes: dict[str, object] = {}

    def source(self, src: dict):
        sha = src.get("sha256")
        if sha is None:
            return None                          # unreadable on the driver: the worker reports why
        if sha not in self.sources:
            try:
                data = Path(src["path"]).read_bytes()
            except OSError:
                return None
            self.sources[sha] = [self.ray.put(data), 0]
        self.sources[sha][1] += 1
        return self.sources[sha][0]

    def release(self, src: dict) -> None:
        entry = self.sources.get(src.get("sha256"))
        if entry is not None:
            entry[1] -= 1
            if entry[1] <= 0:
                del self.sources[src["sha256"]]

    def scene(self, path: str):
        if not self.ship_scenes:
            return None
        if path not in self.scenes:
            from simcapture.render.params import scene_files

            files = scene_files(path)
            base = Path(os.path.commonpath([str(f.parent) for f in files]))
            data = {str(f.relative_to(base)): f.read_bytes() for f in files}
            h = hashlib.sha256()
            for rel in sorted(data):
                h.update(rel.encode() + b"\0" + hashlib.sha256(data[rel]).digest())
            bundle = {"scene": str(files[0].relative_to(base)), "files": data, "sha256": h.hexdigest()}
            self.scenes[path] = self.ray.put(bundle)
        return self.scenes[path]


@dataclass
class _Attempt:
    task: dict
    attempt: int = 1
    history: list = field(default_factory=list)
    gen: object = None
    worker: str | None = None
    result: dict | None = None
    folder: Path | None = None              # driver-side folder the streamed files go into
    files: list = field(default_factory=list)   # [(name, bytes, sha256)] still to receive
    fh: object = None
    hasher: object = None
    got: int = 0


def _node_ids(ray) -> list[str]:
    return [n["NodeID"] for n in ray.nodes() if n.get("Alive")]


def _on_each_node(ray, fn, *args, wait_s: float = 30.0) -> None:
    """Run ``fn(*args)`` once on every live node (no CPU reserved); wait at most ``wait_s``."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    remote = ray.remote(num_cpus=0, max_retries=0)(fn)
    refs = [remote.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote(*args)
            for n in _node_ids(ray)]
    if wait_s > 0 and refs:
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=wait_s)
        for r in ready:
            try:
                ray.get(r)
            except Exception:    # a node that died meanwhile: its temp folder goes with it or at its next task
                pass


def run_ray(tasks: Iterable[dict], workers: int | None, address: str | None, threads: int | None = None, *,
            retries: int = DEFAULT_RETRIES, runtime_env: dict | None = None, stall_s: float = DEFAULT_STALL_S,
            stall_abort_s: float | None = None, notify: Callable[[str], None] | None = None,
            on_progress: Callable[[dict], None] | None = None, poll_s: float = 1.0,
            chunk_bytes: int = CHUNK_BYTES) -> Iterator[dict]:
    """Run the samples as Ray tasks and yield their results (with ``attempts``, ``retries``) as they
    are committed-ready: ``tmp_dir`` is a folder under the task's ``staging`` (``OUT/samples``)."""
    if retries < 0:
        raise ValueError(f"--retries: got {retries}, expected >= 0")
    if chunk_bytes < 1:
        raise ValueError(f"chunk_bytes: got {chunk_bytes}, expected >= 1")
    notify = notify or (lambda msg: print(msg, file=sys.stderr))
    tasks = list(tasks)
    started = connect(address, workers, runtime_env, notify)
    ray = _import_ray()
    job = uuid.uuid4().hex[:12]
    staging = Path(tasks[0]["staging"]) if tasks else None
    probe = {"path": str(staging / f"{_PROBE}{job}") if staging else "", "token": uuid.uuid4().hex}
    try:
        if staging is not None:
            Path(probe["path"]).write_text(probe["token"])
        cpus = ray.cluster_resources().get("CPU", 0)
        n = workers or max(1, int(cpus))
        if workers and workers > cpus:
            notify(f"ray: --workers {workers} is more than the cluster's {cpus:g} CPUs: samples wait for a free "
                   f"CPU (at most {int(cpus)} run at once)")
        if cpus == 0:
            notify("ray: the cluster has no CPU: samples wait until a node with CPUs joins")
        _on_each_node(ray, clean_node, None, wait_s=0)       # stale folders of killed runs, in the background
        need = float(threads or 1)
        remote = ray.remote(num_cpus=need, max_retries=0, num_returns="streaming",
                            _generator_backpressure_num_objects=BACKPRESSURE)(render_sample)
        methods = {t["params"]["method"] for t in tasks}
        inputs = _Inputs(ray, ship_scenes=bool(methods & {"trace", "fast"}))
        common = {"job": job, "probe": probe, "threads": threads, "chunk_bytes": chunk_bytes}
        yield from _drive(ray, remote, inputs, tasks, common, 2 * n, retries, stall_s, stall_abort_s,
                          notify, on_progress, poll_s)
    finally:
        try:
            if ray.is_initialized():
                _on_each_node(ray, clean_node, job)
        finally:
            if probe["path"]:
                Path(probe["path"]).unlink(missing_ok=True)
            if started:
                ray.shutdown()


def _drive(ray, remote, inputs, tasks, common, max_inflight, retries, stall_s, stall_abort_s,
           notify, on_progress, poll_s) -> Iterator[dict]:
    queue = collections.deque(_Attempt(t) for t in tasks)
    active: dict = {}                          # generator -> _Attempt
    counts = {"queued": len(queue), "pending": 0, "running": 0, "retried": 0}
    last_event = last_report = time.monotonic()

    def progress():
        counts.update(queued=len(queue), pending=sum(a.worker is None for a in active.values()),
                      running=sum(a.worker is not None for a in active.values()))
        if on_progress:
            on_progress(dict(counts))

    def submit(a: _Attempt):
        t = dict(a.task, **common)
        a.gen = remote.remote(t, inputs.source(a.task["source"]), inputs.scene(a.task["params"]["scene"]))
        active[a.gen] = a

    def drop(a: _Attempt):
        active.pop(a.gen, None)
        inputs.release(a.task["source"])
        if a.fh is not None:
            a.fh.close()
        if a.folder is not None:
            shutil.rmtree(a.folder, ignore_errors=True)
        a.fh = a.folder = None

    def lost(a: _Attempt, reason: str) -> dict | None:
        """A lost attempt: resubmit it first, or, over the budget, its ``failed`` result."""
        drop(a)
        a.history.append(f"{reason} (attempt {a.attempt}, {a.worker or 'before it started'})")
        if len(a.history) > retries:
            return {"sample_id": a.task["sample_id"], "status": "failed", "files": {}, "attempts": a.attempt,
                    "retries": a.history, "worker": a.worker,
                    "error": f"worker lost {len(a.history)} times; last: {a.history[-1]}"}
        counts["retried"] += 1
        queue.appendleft(_Attempt(a.task, a.attempt + 1, a.history))
        return None

    def finish(a: _Attempt, res: dict) -> dict:
        drop(a)
        res = dict(res, attempts=a.attempt)
        if a.history:
            res["retries"] = a.history
        return res

    def begin_files(a: _Attempt, res: dict) -> None:
        a.result = res
        a.folder = Path(a.task["staging"]) / f"{TMP_PREFIX}{a.task['sample_id']}-{uuid.uuid4().hex[:8]}-driver"
        a.folder.mkdir()
        a.files = [(name, f["bytes"], f["sha256"]) for name, f in res["files"].items()]

    def next_file(a: _Attempt) -> None:
        """Close the received file; open the next one (empty files need no piece)."""
        if a.fh is not None:
            a.fh.close()
            name, _, sha = a.files.pop(0)
            if a.hasher.hexdigest() != sha:
                raise _Corrupt(f"file {name} of sample {a.task['sample_id']} arrived with a wrong checksum")
            a.fh = None
        while a.files and a.files[0][1] == 0:
            name, _, sha = a.files.pop(0)
            (a.folder / name).touch()
            if hashlib.sha256(b"").hexdigest() != sha:
                raise _Corrupt(f"file {name} of sample {a.task['sample_id']} arrived with a wrong checksum")
        if a.files:
            a.fh = open(a.folder / a.files[0][0], "wb")
            a.hasher, a.got = hashlib.sha256(), 0

    def receive(a: _Attempt, item) -> dict | None:
        """One item of a task's stream; returns the result once the sample is complete."""
        if isinstance(item, dict) and item.get("kind") == "start":
            a.worker = item["worker"]
            return None
        if isinstance(item, dict) and item.get("kind") == "result":
            res = {k: v for k, v in item.items() if k not in ("kind", "shipped")}
            if res.get("status") == "fatal":
                raise FatalOutputError(res.get("errno"), res["error"])
            if res.get("status") == "setup_error":
                raise RendererSetupError(res["error"])
            if not item.get("shipped"):
                return finish(a, res)
            begin_files(a, res)
            next_file(a)
        else:
            a.fh.write(item)
            a.hasher.update(item)
            a.got += len(item)
            if a.got >= a.files[0][1]:
                next_file(a)
        if a.result is not None and not a.files and a.fh is None:
            folder, a.folder = a.folder, None
            return finish(a, dict(a.result, tmp_dir=str(folder)))
        return None

    try:
        while queue or active:
            while queue and len(active) < max_inflight:
                submit(queue.popleft())
            progress()
            ready, _ = ray.wait(list(active), num_returns=1, timeout=poll_s)
            now = time.monotonic()
            if not ready:
                idle = now - last_event
                if idle >= stall_s and now - last_report >= stall_s:
                    last_report = now
                    notify(_stall_message(ray, idle, counts, common["threads"]))
                if stall_abort_s is not None and idle >= stall_abort_s:
                    raise WorkerEnvironmentError(f"watchdog: no sample started or finished for {idle:.0f} s "
                                                 f"(--stall-abort {stall_abort_s:g}); {_counts_text(counts)}")
                continue
            last_event = now
            for gen in ready:
                a = active[gen]
                out = None
                try:
                    item = ray.get(next(gen))
                except StopIteration:
                    out = lost(a, "the task ended before its result was complete")
                except _Corrupt as exc:
                    out = lost(a, str(exc))
                except Exception as exc:
                    kind = classify_error(exc)
                    if kind == "repeat":
                        where = a.worker or (f"{exc.ip}, pid {exc.pid}" if getattr(exc, "ip", None) else "node unknown")
                        raise WorkerEnvironmentError(
                            f"a Ray worker ({where}) cannot run samples: "
                            f"{_first_line(exc)}; every node needs the package and its dependencies "
                            "(pip install 'simcapture[ray]' there, or --runtime-env): fix it and rerun to resume") from None
                    if kind == "task":
                        out = finish(a, {"sample_id": a.task["sample_id"], "status": "failed", "files": {},
                                         "worker": a.worker, "error": f"worker error: {_first_line(exc)}"})
                    else:
                        out = lost(a, _first_line(exc))
                else:
                    try:
                        out = receive(a, item)
                    except _Corrupt as exc:
                        out = lost(a, str(exc))
                if out is not None:
                    progress()
                    yield out
    finally:
        for a in list(active.values()):
            drop(a)
            with contextlib.suppress(Exception):
                ray.cancel(a.gen, force=True)


class _Corrupt(RuntimeError):
    """A streamed file whose bytes do not match the worker's checksum."""


def _counts_text(counts: dict) -> str:
    return (f"{counts['running']} running, {counts['pending']} submitted and waiting for a CPU, "
            f"{counts['queued']} not submitted yet")


def _stall_message(ray, idle: float, counts: dict, threads: int | None) -> str:
    try:
        free, total = ray.available_resources().get("CPU", 0), ray.cluster_resources().get("CPU", 0)
        nodes = len(_node_ids(ray))
        cluster = f"the cluster has {free:g} of {total:g} CPUs free on {nodes} live node(s)"
    except Exception as exc:
        cluster = f"the cluster cannot be asked ({type(exc).__name__})"
    return (f"watchdog: no sample started or finished for {idle:.0f} s: {_counts_text(counts)}; each sample "
            f"needs {{'CPU': {threads or 1}}}; {cluster}")
