"""Run directories and files that survive a crash: atomic writes, checkpoints that are checked on load."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import pathlib
import pickle
import pickletools
import re
import socket
import subprocess
import tempfile
import warnings
import zipfile

import torch

from newton_servo.config import REPO_ROOT


class RunError(RuntimeError):
    """A run directory or checkpoint problem; the message says what and where."""


@contextlib.contextmanager
def run_lock(run_dir):
    """Hold `run_dir/.lock` (host and pid) while this process trains the run, so that a second process (another
    study on the same --out, a second --resume) refuses it instead of writing the same checkpoints. A lock left
    by a process of this host that is gone is taken over; a folder this made for the lock goes again if empty."""
    run_dir = pathlib.Path(run_dir)
    made = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    path, me = run_dir / ".lock", f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            break
        except FileExistsError:
            host, _, pid = path.read_text().partition(" ")
            if host == socket.gethostname() and pid.strip().isdigit() and not _alive(int(pid)):
                path.unlink(missing_ok=True)  # its process is gone
                continue
            raise RunError(f"{run_dir} is being trained by process {pid.strip() or '?'} on {host or '?'} "
                           f"(its {path.name}); wait for it, or delete the file if that process is gone") from None
    else:
        raise RunError(f"could not take the lock {path}")
    with os.fdopen(fd, "w") as f:
        f.write(me)
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        if made and not any(run_dir.iterdir()):
            run_dir.rmdir()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # PermissionError: alive, another user's
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: os.umask is process-wide, and atomic writes happen in threads


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` so that a crash leaves either the old file or the new one, never half."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~_UMASK)  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def read_json(path, *keys):
    """The JSON file at `path`, or the value under `keys` in it; None where the file, or a key, is missing or the
    file is not JSON."""
    try:
        data = json.loads(pathlib.Path(path).read_text())
        for k in keys:
            data = data[k]
        return data
    except (OSError, ValueError, KeyError, TypeError):
        return None


EXIT_PARTIAL = 75
"""Exit status of a job that stopped with work left (EX_TEMPFAIL): the same command (train.py: with --resume)
continues it."""


def atomic_torch_save(obj, path) -> None:
    """`torch.save` through a temporary file and a rename (rsl-rl's own save writes in place)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


_CKPT = re.compile(r"^model_(\d+)\.pt$")


def list_checkpoints(run_dir) -> list[tuple[int, pathlib.Path]]:
    """Checkpoints of a run, newest (highest iteration) first."""
    run_dir = pathlib.Path(run_dir)
    found = []
    for p in run_dir.glob("model_*.pt"):
        m = _CKPT.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found, reverse=True)


class UnsafeCheckpointError(RunError):
    """A checkpoint whose pickle asks for objects other than tensors and plain data: refused, never unpickled."""


def load_checkpoint(path, map_location="cpu") -> dict:
    """Load a checkpoint, with a one-line error for a file that is not one of ours.

    Loaded with `weights_only`: the file may build tensors, dicts, lists, tuples, strings and numbers, and call
    nothing, so that a checkpoint from elsewhere cannot run code here. One that asks for more is refused with
    `UnsafeCheckpointError`; one that is not a whole pickle (truncated, foreign bytes) is corrupt."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise RunError(f"checkpoint not found: {path}")
    try:
        with warnings.catch_warnings():  # torch warns of a pickle protocol it did not write before it reads on
            warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
            data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:
        if _whole_pickle(path):  # well formed, yet refused: it asks for objects
            raise UnsafeCheckpointError(f"{path} holds objects other than tensors and plain data; "
                                        "not loaded (loading it could run code)") from None
        raise RunError(f"checkpoint {path} is corrupt or unreadable (not a whole pickle)") from None
    except Exception as exc:  # truncated or foreign files raise many kinds of errors
        raise RunError(f"checkpoint {path} is corrupt or unreadable ({type(exc).__name__})") from None
    if not isinstance(data, dict) or "actor_state_dict" not in data or "newton_servo" not in (data.get("infos") or {}):
        raise RunError(f"{path} is not a newton-servo checkpoint")
    return data


def _whole_pickle(path: pathlib.Path) -> bool:
    """Whether the pickles of a torch file parse opcode by opcode (nothing is built or called): `data.pkl` of a zip
    archive, or the four pickles that open torch's legacy format (magic number, protocol, system, data)."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                name = next(n for n in archive.namelist() if n.rpartition("/")[2] == "data.pkl")
                streams = [io.BytesIO(archive.read(name))]
        else:
            streams = [io.BytesIO(path.read_bytes())] * 4  # genops reads one pickle, up to its STOP
        for stream in streams:
            for _ in pickletools.genops(stream):
                pass
    except Exception:  # noqa: BLE001 (StopIteration: no data.pkl; ValueError: a bad opcode, the end; zip errors)
        return False
    return True


def latest_good_checkpoint(run_dir, map_location="cpu") -> tuple[pathlib.Path, dict] | None:
    """The newest checkpoint that loads; corrupt ones (a kill mid-write of an old version) are skipped.

    A checkpoint refused as unsafe (`UnsafeCheckpointError`) is raised, not skipped: no crash writes one, so it was
    put there, and resuming from an older checkpoint, or from scratch, would train over the run without a word."""
    for _, path in list_checkpoints(run_dir):
        try:
            return path, load_checkpoint(path, map_location)
        except UnsafeCheckpointError:
            raise
        except RunError as exc:
            print(f"[newton-servo] skipping {exc}")
    return None


def git_revision() -> dict:
    """Commit and dirty state of the repository the code runs from.

    Where the code runs from a copy without `.git` (a device machine), `NEWTON_SERVO_COMMIT` names the commit
    the copy was made from; the copy is then not known to be dirty."""
    def run(*args):
        try:
            return subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = run("rev-parse", "HEAD")
    if not commit:
        return {"commit": os.environ.get("NEWTON_SERVO_COMMIT", "unknown"), "dirty": False}
    # the committed study (results/) is output, not code: writing it does not make the code dirty
    return {"commit": commit, "dirty": bool(run("status", "--porcelain", "--", ".", ":(exclude)results"))}


def short_revision() -> str:
    """'1e81591abc' or '1e81591abc+dirty': the commit for a record a person reads."""
    rev = git_revision()
    return rev["commit"][:10] + ("+dirty" if rev["dirty"] else "")


CURVE_KEYS = ("iteration", "env_steps", "progress", "steps_per_s", "Episode_Reward/total", "Metrics/episode_length",
              "Metrics/success", "Metrics/center_error", "Metrics/depth_error_m", "Metrics/visibility",
              "Metrics/survival", "collect_s", "learn_s", "learning_rate", "action_std", "Loss/entropy",
              "Loss/value")
"""The columns of a run's curves.csv (older runs lack the last four)."""


def write_curves(run_dir, history: list[dict], keys: tuple[str, ...] = CURVE_KEYS) -> None:
    """`history`'s rows as the run's curves.csv, the columns `keys` (PPO's by default), atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(keys), extrasaction="ignore")
    w.writeheader()
    for row in history:
        w.writerow({k: row.get(k, "") for k in keys})
    atomic_write_text(pathlib.Path(run_dir) / "curves.csv", buf.getvalue())


def read_curves(run_dir) -> list[dict]:
    path = pathlib.Path(run_dir) / "curves.csv"
    if not path.is_file():
        return []
    rows = []
    for r in csv.DictReader(path.open()):
        rows.append({k: (float(v) if v not in ("", None) else float("nan")) for k, v in r.items()})
        rows[-1]["iteration"] = int(rows[-1]["iteration"])
    return rows
