"""A study's training runs and evaluations as Ray tasks (`--ray ADDRESS`), placed by Ray across the nodes of a
cluster, with no file system shared between the nodes and the driver (the process that runs the study).

- A training run is a streaming task: it trains in a temporary folder of its node and sends the driver, at each
  checkpoint it saves, the run folder's files that changed (checkpoint, curves, config, scene, best policy), and at
  its end the rest (the exported policy, TensorBoard events) with its log. The driver writes them into the study's
  folder in today's layout, curves before checkpoints and the exported policy last, so a driver killed at any point
  holds a run folder that resumes.
- A task that dies (its node lost, its process killed, Ray's memory monitor) is started again, at most
  `RayConfig.retries` times, from the run folder the driver holds: the run goes on from its newest checkpoint.
  A task that fails by itself (an error in the run) is not retried: the study stops with its message.
- An evaluation is a task given the files it reads (the policy's checkpoint, the run's config and scene, a scene
  or gains file), relative to the study's folder; it returns the result, which the driver writes.
- Every task first checks that its node runs the driver's commit (a study is made by one version of the code).

Ray is imported only here, and only when `--ray` is given (`pip install -e ".[cluster]"`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import os
import pathlib
import queue
import shutil
import socket
import sys
import tempfile
import threading

from newton_servo.config import from_dict, to_dict
from newton_servo.rl.selection import run_policy
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import RunError, atomic_write_bytes, atomic_write_json, git_revision, list_checkpoints

LOCAL = "local"
"""`--ray local`: a Ray cluster of this machine's cores, started for the call (and stopped with it)."""
FIRST = ("config.json", "curves.csv")
"""Written before a message's checkpoints: a run folder whose newest checkpoint is there has its curves up to it."""
LAST = ("policy.onnx",)
"""Written after everything else: a run folder with its exported policy is a finished one (`run_done`)."""
SKIP = (".lock",)
"""A run folder's files that stay on the task's node (the lock names the node's process)."""


def sent(path: pathlib.Path) -> bool:
    """Whether a task's file travels to the driver or a driver's to a task: not `SKIP`, not a half-written `.tmp`."""
    return path.name not in SKIP and not path.name.endswith(".tmp")


TASK_PREFIX = "newton-servo-ray-"  # a node task's temporary folder: <TASK_PREFIX><host>.<pid>-<random>


def task_folder() -> tempfile.TemporaryDirectory:
    """A temporary folder for one task on this node, named for its host and process. This host's folders of
    processes that are gone are removed first: a worker killed with SIGKILL never cleans up its own."""
    mine = f"{TASK_PREFIX}{socket.gethostname()}."
    for old in pathlib.Path(tempfile.gettempdir()).glob(f"{mine}*"):
        pid = old.name[len(mine):].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    return tempfile.TemporaryDirectory(prefix=f"{mine}{os.getpid()}-")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


_CONNECTING = threading.Lock()


@dataclasses.dataclass(frozen=True)
class RayConfig:
    """Where a study's tasks run and what each asks of its node."""

    address: str = "auto"
    """'auto' (the cluster this machine joined with `ray start`), 'HOST:PORT' (a head node's), or 'local'."""
    gpus_per_task: float = 0.125
    """GPU fraction each training run and evaluation of a GPU study asks for (8 at once on one GPU, the study's
    default `--jobs` there); a CPU study asks for none."""
    cpus_per_task: float = 1.0
    """CPU cores each task asks for; its torch threads are as many (at least one)."""
    retries: int = 2
    """Times a task that dies is started again (a training run from the newest checkpoint the driver holds)."""

    def __post_init__(self):
        if not 0.0 < self.gpus_per_task <= 1.0:
            raise RunError(f"--ray-gpus-per-task must be in (0, 1], got {self.gpus_per_task}")
        if self.cpus_per_task <= 0.0:
            raise RunError(f"--ray-cpus-per-task must be positive, got {self.cpus_per_task}")
        if self.retries < 0:
            raise RunError(f"--ray-retries must be 0 or more, got {self.retries}")

    def resources(self, device: str) -> dict:
        """The Ray resource request of one task of a study on `device`."""
        return {"num_cpus": self.cpus_per_task, "num_gpus": self.gpus_per_task if device.startswith("cuda") else 0}


def ray_module():
    """Ray, or a RunError saying how to install it."""
    try:
        import ray  # noqa: PLC0415 (an optional extra, imported only for --ray)
    except ImportError:
        raise RunError('--ray needs Ray: pip install -e ".[cluster]"') from None
    return ray


def connect(rc: RayConfig, device: str = "cpu"):
    """Ray, connected to the cluster `rc` names (once per process; a connection made before, by a test or a
    notebook, is used as it is); RunError where a study on a GPU meets a cluster without one."""
    ray = ray_module()
    with _CONNECTING:  # the study's threads: one connection
        if not ray.is_initialized():
            _init(ray, rc)
    if device.startswith("cuda") and not ray.cluster_resources().get("GPU"):
        raise RunError(f"--device {device} --ray {rc.address}: the Ray cluster has no GPU")
    return ray


def _init(ray, rc: RayConfig) -> None:
    try:
        if rc.address == LOCAL:
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=rc.address, log_to_driver=False)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise RunError(f"--ray {rc.address}: could not connect to a Ray cluster ({str(exc).splitlines()[0]}); start "
                       "one with `ray start --head` (README: 'Running on a Ray cluster'), or use --ray local") from None


def describe(rc: RayConfig) -> str:
    """'Ray cluster of 2 nodes (vm, gpu-1): 34 CPUs, 1 GPU', as the cluster is now."""
    ray = connect(rc)
    nodes = sorted({n.get("NodeManagerHostname", "?") for n in ray.nodes() if n.get("Alive")})
    have = ray.cluster_resources()
    gpus = int(have.get("GPU", 0))
    return (f"Ray cluster of {len(nodes)} node{'s' * (len(nodes) != 1)} ({', '.join(nodes)}): "
            f"{int(have.get('CPU', 0))} CPUs" + (f", {gpus} GPU{'s' * (gpus != 1)}" if gpus else ""))


def node_task_slots(ray, rc: RayConfig, device: str) -> int:
    """How many tasks of `rc`'s request the cluster runs at once now (at least 1)."""
    have = ray.cluster_resources()
    slots = have.get("CPU", 1.0) / rc.cpus_per_task
    if device.startswith("cuda"):
        slots = min(slots, have.get("GPU", 0.0) / rc.gpus_per_task)
    return max(1, int(slots))


# ---- files between the driver and the tasks


def pack(root: pathlib.Path, paths) -> dict[str, bytes]:
    """The files at `paths` (each a file, or a folder whose plain files are taken, not its subfolders) as
    {path relative to `root`: bytes}; a path that does not exist is left out."""
    root = pathlib.Path(root)
    out = {}
    for path in map(pathlib.Path, paths):
        files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path] if path.is_file() else []
        out.update((str(f.relative_to(root)), f.read_bytes()) for f in files if sent(f))
    return out


def unpack(root: pathlib.Path, files: dict[str, bytes], removed=()) -> None:
    """Write `files` under `root` (atomically, `FIRST` first, checkpoints after, `LAST` last) and delete `removed`."""
    root = pathlib.Path(root)

    def order(name: str) -> int:
        base = pathlib.PurePath(name).name
        return 0 if base in FIRST else 3 if base in LAST else 2 if base.endswith(".pt") else 1

    for name in sorted(files, key=lambda n: (order(n), n)):
        target = (root / name).resolve()
        if not target.is_relative_to(root.resolve()):
            raise RunError(f"a task sent a file outside its folder: {name}")
        atomic_write_bytes(target, files[name])
    for name in removed:
        (root / name).unlink(missing_ok=True)


def policy_files(run: pathlib.Path) -> list[pathlib.Path]:
    """What an evaluation of the run in folder `run` reads: its policy's checkpoint, config and scene."""
    policy = run_policy(run)
    if policy is None:
        raise RunError(f"{run} holds no checkpoint to evaluate")
    return [policy, run / "config.json", *sorted(run.glob("*.usda"))]


class FolderWatch:
    """The files of a folder that changed (size or modification time) or went since the last `changes()`."""

    def __init__(self, folder: pathlib.Path):
        self.folder = folder
        self.seen: dict[str, tuple[int, int]] = {}

    def changes(self) -> tuple[dict[str, bytes], list[str]]:
        now = {}
        for p in sorted(self.folder.iterdir()) if self.folder.is_dir() else []:
            if p.is_file() and sent(p):
                st = p.stat()
                now[p.name] = (st.st_size, st.st_mtime_ns)
        changed = {name: (self.folder / name).read_bytes() for name, key in now.items() if self.seen.get(name) != key}
        removed = sorted(set(self.seen) - set(now))
        self.seen = now
        return changed, removed


# ---- on a node


def check_code(revision: dict) -> None:
    """RunError where this node runs another commit than the driver's (both known)."""
    mine = git_revision()["commit"]
    theirs = revision.get("commit", "unknown")
    if "unknown" not in (mine, theirs) and mine != theirs:
        raise RunError(f"node {socket.gethostname()} runs newton-servo at commit {mine[:10]}, the study's driver at "
                       f"{theirs[:10]}: install the same commit on every node")


def task_device(device: str) -> str:
    """A study's device as a task sees it: Ray gives a GPU task its GPU as the only visible one."""
    return "cuda:0" if device.startswith("cuda") else device


def on_node(cfg, folder: str):
    """A study's config (with `out`, `ray` and `device`) as an evaluation task sees it: the study's folder is the
    one its files were sent to, it starts no cluster of its own, its device is the node's."""
    return dataclasses.replace(cfg, out=folder, ray=None, device=task_device(cfg.device))


def train_task(cfg_dict: dict, name: str, files: dict[str, bytes], resume: bool, threads: int, revision: dict,
               argv: list[str]):
    """Train one run (a Ray streaming task): yields {'kind': 'start'}, one {'kind': 'checkpoint'} per checkpoint
    saved and {'kind': 'end'}, each with the run folder's changed files, the files it removed and the new lines of
    its log. The run records `argv`, the driver's command line, as the command that made it."""
    import torch  # noqa: PLC0415

    from newton_servo.rl.train import train_job  # noqa: PLC0415 (newton, rsl-rl: on the node only)

    check_code(revision)
    sys.argv = list(argv)  # a worker process runs one task at a time; config.json's `command` reads it
    torch.set_num_threads(max(1, threads))
    cfg = from_dict(TrainConfig, cfg_dict)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, device=task_device(cfg.env.device)))
    with task_folder() as tmp:
        path = pathlib.Path(tmp) / name
        unpack(path, files)
        watch, out, messages = FolderWatch(path), io.StringIO(), queue.Queue()
        watch.changes()  # what the driver sent is what it holds
        newest = list_checkpoints(path)
        start = newest[0][0] if newest else 0

        def message(kind: str, **extra) -> dict:
            changed, removed = watch.changes()
            text = out.getvalue()
            out.seek(0)
            out.truncate()
            return {"kind": kind, "files": changed, "removed": removed, "log": text, **extra}

        def saved(runner, checkpoint: str) -> None:  # a checkpoint, or the best policy so far
            messages.put(message("checkpoint", iteration=runner.current_learning_iteration))

        def work() -> None:
            try:
                with contextlib.redirect_stdout(out):
                    result = train_job(cfg, path, resume=resume, print_every=25, save_hooks=[saved])
                messages.put(message("end", finished=result.finished, iteration=result.iteration,
                                     train_wall_s=result.train_wall_s))
            except BaseException as exc:  # noqa: BLE001 (raised again in the task's own thread)
                messages.put({"kind": "error", "error": exc})

        yield {"kind": "start", "node": socket.gethostname(), "pid": os.getpid(), "iteration": start,
               "files": {}, "removed": [], "log": ""}
        thread = threading.Thread(target=work, name=f"train {name}", daemon=True)
        thread.start()
        while True:
            msg = messages.get()
            if msg["kind"] == "error":
                thread.join()
                raise msg["error"]
            yield msg
            if msg["kind"] == "end":
                break
        thread.join()


def eval_task(fn, cfg, args: tuple, files: dict[str, bytes], revision: dict) -> dict:
    """One evaluation (a Ray task): `files` written under a temporary folder, then `fn(on_node(cfg, folder), *args)`."""
    check_code(revision)
    with task_folder() as tmp:
        unpack(pathlib.Path(tmp), files)
        return fn(on_node(cfg, tmp), *args)


# ---- on the driver


@functools.lru_cache(maxsize=None)
def _remote(ray, fn):
    """`ray.remote(fn)`, made once per process (Ray exports a remote function when it is made)."""
    return ray.remote(fn)


class RemoteRun:
    """A training task as the study's signal handler sees its subprocesses: `send_signal` and `kill` cancel it (the
    driver keeps the newest checkpoint it received, which the next call goes on from)."""

    def __init__(self, ray, ref):
        self.ray, self.ref = ray, ref

    def send_signal(self, signum) -> None:
        self.ray.cancel(self.ref, force=True)

    kill = send_signal


def retryable(ray, exc: BaseException) -> bool:
    """Whether `exc` is a task's death (its node or process gone), not an error of the run itself."""
    e = ray.exceptions
    if isinstance(exc, (e.RayTaskError, e.TaskCancelledError)):
        return False
    return isinstance(exc, e.RayError)


def remote_train(rc: RayConfig, train_cfg: TrainConfig, path: pathlib.Path, resume: bool, log_file, procs: set | None,
                 on_start=None) -> dict:
    """Run one training task for the run folder `path` (its files sent along where it `resume`s), writing what it
    sends into `path` and its log into `log_file`; its 'end' message. Raises Ray's exception where the task died or
    was cancelled, the run's own where it failed."""
    ray = connect(rc, train_cfg.env.device)
    task = _remote(ray, train_task).options(num_returns="streaming", max_retries=0, name=f"train {path.name}",
                                            **rc.resources(train_cfg.env.device))
    files = pack(path, [path]) if resume else {}  # what it goes on from
    ref = task.remote(to_dict(train_cfg), path.name, files, resume, max(1, int(rc.cpus_per_task)), git_revision(),
                      sys.argv)
    handle = RemoteRun(ray, ref)
    if procs is not None:
        procs.add(handle)
    try:
        for item in ref:
            msg = ray.get(item)
            unpack(path, msg["files"], msg["removed"])
            if msg["log"]:
                log_file.write(msg["log"])
                log_file.flush()
            if msg["kind"] == "start" and on_start is not None:
                on_start(msg)
            if msg["kind"] == "end":
                return msg
        raise RunError(f"the training task of {path.name} ended without its last message")
    finally:
        if procs is not None:
            procs.discard(handle)


@dataclasses.dataclass(frozen=True)
class RemoteEval:
    """One evaluation to run as a task: `fn(on_node(cfg, folder), *args)` on a node, given the files at `paths`
    (relative to the study's folder `cfg.out` there as here); its result is written to `out`. `job` is the study's
    own record of it, handed back with the result."""

    out: pathlib.Path
    fn: object
    cfg: object
    args: tuple
    job: object
    paths: tuple = ()


def remote_evaluations(rc: RayConfig, device: str, jobs: list[RemoteEval], on_result, deadline) -> int:
    """Run `jobs` as tasks (as many in flight as the cluster runs at once, none started once `deadline` has
    passed), writing each result to its `out` and then calling `on_result(job.job, result)` as each ends; how many
    were not started. A task that dies is started again by Ray (`rc.retries`)."""
    ray = connect(rc, device)
    task = _remote(ray, eval_task).options(max_retries=rc.retries, **rc.resources(device))
    slots = node_task_slots(ray, rc, device)
    revision, pending, todo = git_revision(), {}, list(jobs)
    try:
        while todo or pending:
            while todo and len(pending) < slots and not deadline.passed():
                job = todo.pop(0)
                files = pack(pathlib.Path(job.cfg.out), job.paths)
                pending[task.remote(job.fn, job.cfg, job.args, files, revision)] = job
            if not pending:
                break
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            result = ray.get(ready[0])
            atomic_write_json(job.out, result)
            on_result(job.job, result)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
    return len(todo)
