"""Reading a recorded episode back, headless (Rerun's own `rerun.chunk.RrdReader`), or showing it in Rerun's viewer:
a native window where there is a display, a browser page otherwise (`serve_web`). Every server started here listens on
127.0.0.1 unless told otherwise."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse

from newton_servo.runio import RunError


def summarise_rrd(path) -> dict:
    """What a recording holds, read back with Rerun's own reader (`rerun.chunk.RrdReader`)."""
    import rerun.chunk as rc  # noqa: PLC0415 (defers rerun: argument errors come first)

    try:
        reader = rc.RrdReader(str(path))
        chunks = list(reader.stream())
    except Exception as exc:  # Rerun raises its own error types for foreign files
        raise RunError(f"{path} is not a readable Rerun recording ({type(exc).__name__}: {exc})") from None
    entities: dict[str, int] = {}
    steps: set[int] = set()
    sim_time = 0.0
    summary = None
    for ch in chunks:
        path_ = str(ch.entity_path)
        if path_.startswith("/__"):
            continue
        entities[path_] = entities.get(path_, 0) + ch.num_rows
        batch = ch.to_record_batch()
        names = batch.schema.names
        if "step" in names:
            steps.update(v for v in batch.column("step").to_pylist() if v is not None)
        if "sim_time" in names:
            vals = [v for v in batch.column("sim_time").to_pylist() if v is not None]
            if vals:
                last = max(vals)
                sim_time = max(sim_time, last.total_seconds() if hasattr(last, "total_seconds") else float(last) * 1e-9)
        if path_ == "/episode/summary" and "TextDocument:text" in names:
            summary = json.loads(batch.column("TextDocument:text").to_pylist()[-1][0])
    return {
        "file": str(path),
        "entities": dict(sorted(entities.items())),
        "steps": max(steps) if steps else 0,  # policy steps taken; step 0 is the initial state
        "frames": len(steps),
        "duration_s": round(sim_time, 4),
        "final_metrics": summary,
    }


def format_summary(s: dict) -> str:
    lines = [f"{s['file']}: {s['steps']} policy steps ({s['frames']} frames), {s['duration_s']:.2f} s simulated",
             "entities (rows):"]
    lines += [f"  {name}  ({rows})" for name, rows in s["entities"].items()]
    if s["final_metrics"]:
        lines.append("final metrics:")
        lines += [f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}" for k, v in s["final_metrics"].items()]
    return "\n".join(lines)


DEFAULT_BIND = "127.0.0.1"
"""Where every server we start listens unless `--bind` says otherwise: this machine only (Rerun's own is 0.0.0.0)."""
WEB_PORT = 9090
"""`replay.py --web`'s page, Rerun's default web viewer port."""
GRPC_PORT = 9876
"""The port Rerun's gRPC server takes by default: `replay.py --web` loads the recording from it, a viewer listens on it."""
LIVE_URL = f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
"""Where `EpisodeRecorder(live=True)` streams: a viewer already running on this machine (the recorder is a client)."""


def has_display() -> bool:
    """Whether a native window can open: on Linux an X11 or Wayland display; macOS and Windows always have one."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str:
    """Rerun's CLI binary itself (`RERUN_CLI_PATH` when set, as `rerun_cli` honours), not the Python wrapper in
    front of it, so that signals reach it."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    import rerun_cli  # noqa: PLC0415 (defers rerun)

    bundled = pathlib.Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if bundled.is_file():
        return str(bundled)
    return shutil.which("rerun") or str(pathlib.Path(sys.executable).parent / "rerun")


def open_viewer(path, bind: str = DEFAULT_BIND) -> int:
    """Open a recording in the native Rerun viewer, its server listening on `bind`; the viewer's exit status."""
    if not has_display():
        raise RunError("no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY unset): "
                       "use --web to serve it to a browser, or --summary")
    summarise_rrd(path)  # refuse a file that is not a recording before starting a viewer
    return subprocess.call([rerun_executable(), "--bind", bind, str(path)])


def serve_web(path, bind: str = DEFAULT_BIND, port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> int:
    """Serve a recording to a browser until Ctrl-C (then status 0): Rerun's web viewer on http://bind:port, the
    recording from Rerun's gRPC server on bind:grpc_port. Port 0 picks a free one.

    The file is sent into the server as a client, not handed to it on its command line: a Rerun 0.41 server given a
    file busy-loops a core once the file is read (`re_grpc_server::spawn_from_rx_set`); one fed by an SDK idles.
    """
    import rerun as rr  # noqa: PLC0415 (defers rerun)
    import rerun.chunk as rc  # noqa: PLC0415

    summarise_rrd(path)
    port, grpc_port = free_port(bind, port, "--port"), free_port(bind, grpc_port, "--grpc-port")
    host, shown = _hosts(bind)
    cmd = [rerun_executable(), "--serve-web", "--bind", bind, "--port", str(grpc_port),
           "--web-viewer-port", str(port)]
    env = {"RUST_LOG": "warn", **os.environ}  # Rerun's INFO lines name its own URLs: ours is printed below
    # its own session: a Ctrl-C reaches this process only, which stops the server and reports
    server = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, env=env,
                              start_new_session=True)
    restore = _interrupt_on_signals()
    try:
        _wait_listening(server, host, grpc_port)
        grpc_url = f"rerun+http://{shown}:{grpc_port}/proxy"
        rec = rr.RecordingStream("newton_servo", recording_id=pathlib.Path(path).stem)
        rec.set_sinks(rr.GrpcSink(f"rerun+http://{_in_url(host)}:{grpc_port}/proxy"))
        rr.send_chunks(rc.RrdReader(str(path)).stream(), recording=rec)
        rec.flush(timeout_sec=60.0)
        rec.disconnect()  # the server keeps what it got for the browsers that connect later
        _wait_listening(server, host, port)
        print(f"serving {path} on http://{shown}:{port}/?url={urllib.parse.quote(grpc_url, safe='')} "
              "(Ctrl-C stops)", flush=True)
        return _wait_interruptibly(server)
    except KeyboardInterrupt:
        return 0
    finally:
        restore()
        _stop(server)


def free_port(bind: str, port: int, flag: str) -> int:
    """`port` (or, for 0, a free one) after checking that nothing listens on it at `bind`."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        if os.name == "posix":  # as Rerun's server does, so that a port in TIME_WAIT counts as free
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError as exc:
            raise RunError(f"cannot listen on {bind} port {port} ({exc.strerror}); pass another {flag}") from None
        return s.getsockname()[1]


def check_viewer(url: str, timeout_s: float = 2.0) -> None:
    """Raise RunError unless something listens at a Rerun gRPC URL (`rerun+http://HOST:PORT/proxy`)."""
    u = urllib.parse.urlsplit(url)
    port = u.port or (80 if u.scheme == "rerun+http" else 443)
    try:
        socket.create_connection((u.hostname, port), timeout=timeout_s).close()
    except OSError:
        raise RunError(f"no Rerun viewer listens at {url}: start one (`rerun --bind 127.0.0.1`, or without a "
                       "display `rerun --serve-web --bind 127.0.0.1`) or leave out --rerun-live") from None


def _hosts(bind: str) -> tuple[str, str]:
    """The address to reach a server bound to `bind` from here, and the one to print for a browser."""
    wildcard = {"0.0.0.0": "127.0.0.1", "::": "::1"}
    host = wildcard.get(bind, bind)
    return host, _in_url(socket.gethostname() if bind in wildcard else host)


def _in_url(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _wait_listening(server: subprocess.Popen, host: str, port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if server.poll() is not None:
            raise RunError(f"Rerun's server exited with status {server.returncode} before listening on port {port}")
        try:
            socket.create_connection((host, port), timeout=1.0).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise RunError(f"Rerun's server did not listen on {host} port {port} within {timeout_s:g} s") from None
            time.sleep(0.1)


def _interrupt_on_signals():
    """Turn SIGINT, SIGTERM and SIGHUP into KeyboardInterrupt while serving, so that the server is stopped, not
    orphaned (SIGINT too: a process started in the background of a script without job control inherits it ignored,
    and Python then installs no Ctrl-C handler of its own); returns the function that restores the previous
    handlers."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    signals = [getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)]
    previous = {s: signal.signal(s, interrupt) for s in signals}

    def restore() -> None:
        for s, handler in previous.items():
            signal.signal(s, handler)

    return restore


def _wait_interruptibly(server: subprocess.Popen, poll_s: float = 0.2) -> int:
    """The server's exit status, waiting in short slices: a signal that the OS hands to another thread (Rerun's SDK
    runs its own) does not interrupt a blocking wait in the main thread, so a single `wait()` could miss a Ctrl-C;
    between slices Python runs the handler (KeyboardInterrupt for SIGINT)."""
    while True:
        try:
            return server.wait(timeout=poll_s)
        except subprocess.TimeoutExpired:
            continue


def _stop(server: subprocess.Popen, timeout_s: float = 10.0) -> None:
    if server.poll() is not None:
        return
    if os.name == "posix":
        server.send_signal(signal.SIGINT)
    else:
        server.terminate()
    try:
        server.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        server.kill()
        server.wait()
