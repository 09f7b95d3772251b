"""A throwaway multi-node Ray cluster on this machine, for the Ray executor's tests and benchmark.

Each node is one ``ray start --block`` process with its own ``--temp-dir`` and its own ``TMPDIR``
(so its tasks' temporary folders are its own). A node can be started in a private mount namespace
(``unshare -rm``, no root needed) in which some of the driver's folders are hidden under an empty
tmpfs: that node has no access to the driver's inputs or OUT, like a machine without a shared file
system. Everything is stopped by process id: the processes each ``ray start`` spawned (found
through ``/proc``, remembered across a killed raylet), never ``ray stop`` (which would stop every
Ray of the machine's user).

    with LocalCluster(root) as c:
        c.add_node(num_cpus=0, head=True)
        c.add_node(num_cpus=2, hide=[driver_folder])
        generate(config, executor="ray", address=c.address)

The cluster uses Ray's token authentication when Ray does: the environment of the nodes and of
:meth:`LocalCluster.env` sets ``RAY_AUTH_MODE=token``.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["LocalCluster", "Node", "can_hide_folders", "processes"]


def can_hide_folders() -> bool:
    """Whether ``unshare -rm`` (a user and mount namespace) works here."""
    if not shutil.which("unshare"):
        return False
    return subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode == 0


def processes() -> dict[int, tuple[int, str, str]]:
    """``{pid: (ppid, start time, command line)}`` of this machine's processes (from ``/proc``)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        out[int(d)] = (int(fields[1]), fields[19], cmd)
    return out


@dataclass
class Node:
    name: str
    temp_dir: Path
    tmpdir: Path
    proc: subprocess.Popen
    log: Path
    known: dict = field(default_factory=dict)      # pid -> start time, every process seen under this node

    def scan(self, procs=None) -> dict[int, tuple[int, str, str]]:
        """This node's live processes (descendants of its ``ray start``), remembered in ``known``."""
        procs = procs if procs is not None else processes()
        mine = {self.proc.pid} | {p for p, (_, start, _) in procs.items() if self.known.get(p) == start}
        grew = True
        while grew:
            grew = False
            for p, (pp, _, cmd) in procs.items():
                if p not in mine and (pp in mine or f"temp_dir={self.temp_dir}" in cmd
                                      or f"temp-dir={self.temp_dir}" in cmd):
                    mine.add(p)
                    grew = True
        live = {p: procs[p] for p in mine if p in procs}
        self.known.update({p: v[1] for p, v in live.items()})
        return live

    def raylet(self) -> int:
        for p, (_, _, cmd) in self.scan().items():
            if "/raylet " in cmd.split("--", 1)[0] + " ":
                return p
        raise RuntimeError(f"node {self.name}: no raylet running")

    def node_id(self) -> str:
        for _, (_, _, cmd) in self.scan().items():
            for arg in cmd.split():
                if arg.startswith("--node_id="):
                    return arg.split("=", 1)[1]
        raise RuntimeError(f"node {self.name}: no raylet running")

    def task_processes(self, title: str = "ray::render_sample") -> list[int]:
        """Worker processes of this node executing a task ``title`` right now."""
        return [p for p, (_, _, cmd) in self.scan().items() if cmd.startswith(title)]


class LocalCluster:
    """Ray nodes on this machine under ``root`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike, *, health_check_ms: int = 500):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        # Ray's socket paths (under --temp-dir) must stay below 107 bytes: a short folder of their own
        self.ray_dirs = Path(tempfile.mkdtemp(prefix="scray-", dir="/tmp"))
        self.nodes: list[Node] = []
        self.address: str | None = None
        self.health_check_ms = health_check_ms

    def env(self, **extra) -> dict:
        """The environment of the nodes and of a driver that joins them."""
        env = dict(os.environ, RAY_AUTH_MODE="token", **extra)
        env.pop("RAY_ADDRESS", None)
        return env

    def add_node(self, num_cpus: int, *, head: bool = False, hide: list | tuple = (), timeout_s: float = 90.0) -> Node:
        """Start a node (the first must be ``head``); ``hide``: folders that are empty on this node."""
        name = "head" if head else f"node{len(self.nodes)}"
        temp_dir = self.ray_dirs / name
        tmpdir = self.root / f"tmp-{name}"
        tmpdir.mkdir(parents=True, exist_ok=True)
        cmd = [str(Path(sys.executable).with_name("ray")), "start", "--block", f"--num-cpus={num_cpus}",
               f"--temp-dir={temp_dir}", "--disable-usage-stats"]
        if head:
            port = _free_port()
            cmd += ["--head", f"--port={port}", "--include-dashboard=false"]
            self.address = f"127.0.0.1:{port}"
        else:
            cmd += [f"--address={self.address}"]
        if hide:
            mounts = " && ".join(f"mkdir -p {shlex.quote(str(h))} && mount -t tmpfs none {shlex.quote(str(h))}"
                                 for h in hide)
            cmd = ["unshare", "-rm", "sh", "-c", f"{mounts} && exec {shlex.join(cmd)}"]
        env = self.env(TMPDIR=str(tmpdir), RAY_health_check_period_ms=str(self.health_check_ms),
                       RAY_health_check_failure_threshold="4", RAY_health_check_initial_delay_ms="0")
        log = self.root / f"{name}.log"
        with open(log, "wb") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        node = Node(name, temp_dir, tmpdir, proc, log)
        self.nodes.append(node)
        deadline = time.monotonic() + timeout_s
        while b"block forever" not in log.read_bytes():
            if proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"ray node {name} did not start: {log.read_text()[-2000:]}")
            time.sleep(0.2)
        node.scan()
        return node

    def kill(self, node: Node, pid: int | None = None) -> None:
        """``kill -9`` one process of ``node`` (default: its raylet, i.e. the node dies)."""
        node.scan()
        os.kill(pid if pid is not None else node.raylet(), signal.SIGKILL)

    def stop_node(self, node: Node, procs=None) -> None:
        """Kill every process of ``node`` (by pid; those seen under it before included) and forget it."""
        for p, (_, start, _) in node.scan(procs if procs is not None else processes()).items():
            if node.known.get(p) == start:
                try:
                    os.kill(p, signal.SIGKILL)
                except OSError:
                    pass
        try:
            node.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self.nodes.remove(node)

    def stop(self) -> None:
        """Stop every node (:meth:`stop_node`) and remove the Ray temp folders."""
        procs = processes()
        for node in list(self.nodes):
            self.stop_node(node, procs)
        shutil.rmtree(self.ray_dirs, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
