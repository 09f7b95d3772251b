"""What a worker does for one sample (the same code for the serial, process-pool and Ray executors).

A worker process keeps its renderers loaded between samples (:func:`get_renderer`, keyed by
``(method, scene, defines)``; the plan orders samples by that key). One sample:

1. read, hash (against the plan's sha256) and decode the source; crop it (:func:`crop_box`);
2. render into a fresh temporary sample folder ``<staging>/.tmp-<sample_id>-<random>``;
3. list the files written, with sizes and sha256.

The result goes back to the driver, which alone moves the folder into place and appends the
manifest record (:mod:`simcapture.dataset.job`). On Ray (:mod:`simcapture.dataset.ray_executor`)
the source bytes and the scene come with the task, and the folder is rendered into ``OUT/samples``
when the node sees OUT (a shared file system), else into the node's temp space and streamed back.

Failures: a bad source or a renderer exception makes a ``failed`` result with the reason; an
output error (disk full, permission, read-only file system) raises :class:`FatalOutputError`,
which stops the job.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import time
import traceback
import uuid
from collections import OrderedDict
from pathlib import Path

from simcapture import io

from .renderers import make_renderer
from .sources import SourceError, check_source, crop_box, load_source

__all__ = ["FATAL_ERRNOS", "FatalOutputError", "RendererSetupError", "is_fatal_output_error", "fatal_output_error", "init_worker", "get_renderer", "run_sample",
           "file_digests", "data_digest", "TMP_PREFIX"]

TMP_PREFIX = ".tmp-"
#: errno values that mean "the output cannot be written": the job stops instead of failing samples.
FATAL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS})
_MAX_SESSIONS = 2
_SESSIONS: "OrderedDict[tuple, object]" = OrderedDict()
_THREADS: int | None = None
_DEFAULT_THREADS: list[int] = []      # drjit's own thread count, once this process has changed it


class FatalOutputError(io.OutputError):
    """Writing the dataset's output failed in a way that retrying other samples cannot fix."""


class RendererSetupError(RuntimeError):
    """The renderer (scene session) cannot be created from the config: the job stops."""


def _output_errno(exc: BaseException) -> int | None:
    """The fatal errno behind ``exc``, if any. Libraries that write files in C (OpenEXR, Mitsuba's
    bitmap writer) raise ``RuntimeError`` with the C library's message instead of an ``OSError``:
    those are recognised by the ``strerror`` text of a fatal errno, through the exception chain."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in FATAL_ERRNOS:
            return exc.errno
        text = str(exc)
        for code in FATAL_ERRNOS:
            if os.strerror(code) in text:
                return code
        exc = exc.__cause__ or exc.__context__
    return None


def is_fatal_output_error(exc: BaseException) -> bool:
    """Whether ``exc`` means the output cannot be written (disk full, permission, read-only)."""
    return isinstance(exc, io.OutputError) or _output_errno(exc) is not None


def fatal_output_error(exc: BaseException, what: str) -> FatalOutputError:
    code = _output_errno(exc) if not isinstance(exc, OSError) or exc.errno is None else exc.errno
    reason = {errno.ENOSPC: "no space left on device (disk full)", errno.EDQUOT: "disk quota exceeded",
              errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
              errno.EPERM: "permission denied"}.get(code, str(exc))
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    detail = "" if isinstance(exc, OSError) else f" [{type(exc).__name__}: {exc}]"
    return FatalOutputError(code, f"{what}: {reason}{where}{detail}")


def _exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """A pool worker whose driver died (``kill -9``) would otherwise sleep forever, or finish its
    sample into a temporary folder nobody commits: it exits as soon as it is re-parented."""
    import threading

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def init_worker(threads: int | None = None, parent_pid: int | None = None) -> None:
    """Per-process set-up: the render thread count for this worker (``None``: the library default),
    and, for a pool worker, exit when the driver process ``parent_pid`` dies.

    Drops renderers kept from an earlier job in this process, so that each job loads its sessions
    itself (and its load times are its own)."""
    global _THREADS
    _THREADS = threads
    _SESSIONS.clear()
    if parent_pid is not None:
        _exit_with_parent(parent_pid)


def get_renderer(method: str, scene: str, defines: dict) -> tuple[object, float]:
    """This process' renderer for the session key, created on first use; returns ``(renderer, load_time_s)``."""
    key = (method, scene, tuple(sorted(defines.items())))
    if key in _SESSIONS:
        _SESSIONS.move_to_end(key)
        return _SESSIONS[key], 0.0
    t0 = time.perf_counter()
    threaded = _THREADS and method in ("trace", "fast")
    if threaded and _DEFAULT_THREADS:
        # With drjit 1.5 / mitsuba 3.9.1 a scene load in a process whose thread count was set to 1
        # deadlocks (in OpenEXR's reader, measured here: the first load, and any later one, e.g. a
        # new session or a new job in a reused pool/Ray worker): load with the default count.
        import drjit as dr
        dr.set_thread_count(_DEFAULT_THREADS[0])
    renderer = make_renderer(method, scene, defines)
    if threaded:
        # Workers share the cores: each renders with cores/workers threads, set after the load.
        import drjit as dr
        if not _DEFAULT_THREADS:
            _DEFAULT_THREADS.append(dr.thread_count())
        dr.set_thread_count(_THREADS)
    _SESSIONS[key] = renderer
    while len(_SESSIONS) > _MAX_SESSIONS:
        _SESSIONS.popitem(last=False)
    return renderer, time.perf_counter() - t0


def file_digests(folder: Path) -> dict[str, dict]:
    """``{name: {"bytes", "sha256"}}`` of the plain files in ``folder`` (sorted by name)."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.is_file():
            out[p.name] = {"bytes": p.stat().st_size, "sha256": io.sha256_file(p)}
    return out


def data_digest(files: dict[str, dict]) -> str:
    """One sha256 over the image files' checksums (``.json`` metadata, which holds timings, left out)."""
    h = hashlib.sha256()
    for name in sorted(files):
        if not name.endswith(".json"):
            h.update(f"{name}:{files[name]['sha256']}\n".encode())
    return h.hexdigest()


def _point_record_at_final_folder(tmp: Path, renames: dict[str, str]) -> None:
    """The renderer's ``capture.json`` names the folder it wrote into (the temporary one) and the scene
    file it loaded (on a Ray node: the node's copy). Rewrite it (atomically) to name the sample's final
    folder and the config's scene file, as a serial run writes it: ``renames`` maps old to new text."""
    cj = tmp / "capture.json"
    if not cj.is_file():
        return
    text = orig = cj.read_text()
    for old, new in renames.items():
        text = text.replace(old, new)
    if text != orig:
        with io.atomic_path(cj) as t:
            t.write_text(text)


def run_sample(task: dict) -> dict:
    """Render one planned sample. ``task``: a :class:`~simcapture.dataset.plan.SampleSpec` as a dict plus

    - ``staging``: the folder the temporary sample folder is made in;
    - ``final`` (optional, default ``staging``): the folder the sample will be committed into (the
      temporary folder's name in ``capture.json`` is rewritten to ``final/<sample_id>``);
    - ``source_data`` (optional): the source's bytes, shipped by the driver (Ray), instead of reading
      ``source.path``;
    - ``scene_local`` (optional): where this node keeps its copy of ``params.scene`` (Ray); the
      renderer loads it, and ``capture.json`` names ``params.scene`` as in any other run.
    """
    t_start = time.perf_counter()
    p = task["params"]
    res = {"sample_id": task["sample_id"], "status": "failed", "error": None, "files": {}, "tmp_dir": None,
           "crop_px": None, "mc_rel_error": None, "total_rel_error": None, "render_time_s": 0.0, "load_time_s": 0.0,
           "worker": task.get("worker") or f"{os.uname().nodename}:{os.getpid()}"}

    def finish(**kw):
        res.update(kw)
        res["time_s"] = time.perf_counter() - t_start
        return res

    # 1. source
    try:
        src = task["source"]
        if task.get("source_data") is not None:
            img, _ = check_source(task["source_data"], src["path"], min_size_px=p["min_size_px"],
                                  expect_sha256=src["sha256"])
        else:
            img, _ = load_source(src["path"], min_size_px=p["min_size_px"], expect_sha256=src["sha256"])
        c = p["crop"]
        x0, y0, w, h = crop_box(img.shape[:2], p["film_aspect"], c["scale"], c["u"], c["v"])
        if min(w, h) < p["min_size_px"]:
            raise SourceError(f"too small: the crop of {src['path']!r} is {w}x{h} px; need at least "
                              f"{p['min_size_px']} px on each side (sources.min_size_px, variations.crop_scale)")
        img = img[y0:y0 + h, x0:x0 + w]
        res["crop_px"] = [x0, y0, w, h]
    except SourceError as exc:
        return finish(error=str(exc))

    # 2. renderer (kept loaded by this process)
    scene = task.get("scene_local") or p["scene"]
    try:
        renderer, res["load_time_s"] = get_renderer(p["method"], scene, p["defines"])
    except Exception as exc:
        if is_fatal_output_error(exc):
            raise fatal_output_error(exc, "cannot create the renderer's output") from None
        # the session comes from the config (+ pose): a config problem, not this sample's
        raise RendererSetupError(f"the {p['method']!r} renderer for {p['scene']} could not be created "
                                 f"({type(exc).__name__}: {exc}); fix render.* in the config") from None

    # 3. render into a temporary sample folder
    staging = Path(task["staging"])
    tmp = staging / f"{TMP_PREFIX}{task['sample_id']}-{uuid.uuid4().hex[:8]}{task.get('tmp_suffix', '')}"
    try:
        tmp.mkdir(parents=True)
    except OSError as exc:
        raise fatal_output_error(exc, f"cannot create the sample folder {str(tmp)!r}") from None
    t_render = time.perf_counter()
    try:
        record = renderer.capture(img, tmp, task["seed"], dict(p["overrides"]))
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_fatal_output_error(exc):
            raise fatal_output_error(exc, f"writing sample {task['sample_id']} failed") from None
        if not isinstance(exc, Exception):
            raise
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return finish(error=f"render error: {tb}", render_time_s=time.perf_counter() - t_render)
    render_time = time.perf_counter() - t_render
    try:
        renames = {str(tmp): str(Path(task.get("final") or staging) / task["sample_id"])}
        if scene != p["scene"]:
            renames[str(scene)] = str(p["scene"])
        _point_record_at_final_folder(tmp, renames)
        files = file_digests(tmp)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_fatal_output_error(exc):
            raise fatal_output_error(exc, f"writing sample {task['sample_id']} failed") from None
        raise
    rec = record if isinstance(record, dict) else {}
    return finish(status="done", files=files, mc_rel_error=rec.get("mc_rel_error"),
                  total_rel_error=rec.get("total_rel_error"), render_time_s=render_time, tmp_dir=str(tmp))
