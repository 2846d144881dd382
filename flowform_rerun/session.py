"""Streams and their sinks: an .rrd file, a spawned viewer, a gRPC server for a viewer
elsewhere, and the live stream of a running co-simulation; the checks made before a viewer
starts (the SDK itself only logs such failures, or waits)."""

from __future__ import annotations

import hashlib
import math
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flowform_protocol.recording import Recording
from flowform_rerun import ViewerError, import_rerun
from flowform_rerun.bulk import convert
from flowform_rerun.layout import default_blueprint

if TYPE_CHECKING:
    import rerun as rr

APP_ID = "flowform"
SPAWN_FLUSH_TIMEOUT = 60.0  # s for a spawned viewer to take the data
DEFAULT_PORT = 9876         # the SDK's default viewer / gRPC port


def _recording_id(recording: Recording) -> str:
    """Deterministic per file content: the same recording converts to the same id, two
    different recordings of one run id (e.g. a 5 s and a full run) do not collide."""
    digest = hashlib.sha256(Path(recording.path).read_bytes()).hexdigest()
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"flowform:{recording.run_id}:{digest}"))


def _stream(rr: Any, recording_id: str) -> rr.RecordingStream:
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id, send_properties=False)
    rec.set_log_time_enabled(False)
    return rec


def _name_recording(rec: rr.RecordingStream, recording: Recording) -> None:
    rec.send_recording_name(f"{recording.run_id} ({Path(recording.path).name})")


def save_rrd(recording: Recording, rrd_path: Path, report: str | None = None) -> dict[str, Any]:
    """Convert a recording into an .rrd file (data + default blueprint); return the counts
    of :func:`~flowform_rerun.bulk.convert` plus ``rrd`` and ``bytes``."""
    rr = import_rerun()
    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rrd_path.open("wb").close()   # an unwritable path fails here, before the SDK has data
    rec = _stream(rr, _recording_id(recording))
    try:
        try:
            rec.save(rrd_path, default_blueprint=default_blueprint(recording.scenario))
        except RuntimeError as exc:   # the SDK's error for a file it cannot create
            raise ViewerError(f"{rrd_path}: cannot write: {exc}") from None
        _name_recording(rec, recording)
        counts = convert(recording, rec, report=report)
        rec.flush()
    finally:
        rec.disconnect()   # closes the file sink: the footer is written
    counts.update(rrd=str(rrd_path), bytes=rrd_path.stat().st_size)
    return counts


def rerun_executable() -> str | None:
    """The ``rerun`` next to this interpreter (the SDK's own viewer), else the SDK's choice."""
    candidate = Path(sys.executable).parent / "rerun"
    return str(candidate) if candidate.exists() else None


def check_display() -> None:
    """A spawned viewer without a display dies and the SDK waits for it: refuse up front."""
    import os

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are unset): "
                         "use --save FILE.rrd, or --serve and a viewer elsewhere")


def check_port_free(port: int) -> None:
    """The SDK only logs a failed listen and then fails the flush: check the port first."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError as exc:
            raise ViewerError(f"port {port} is not free ({exc.strerror or exc}): choose another with --port") from None


def open_viewer(recording: Recording, serve: bool = False, port: int | None = None,
                report: str | None = None) -> None:
    """Show a recording: spawn a local viewer (returns once the viewer has the data), or,
    with ``serve``, host a gRPC server for a viewer elsewhere and stay until Ctrl-C."""
    rr = import_rerun()
    if serve:
        check_port_free(port or DEFAULT_PORT)
    else:
        check_display()
    rec = _stream(rr, _recording_id(recording))
    blueprint = default_blueprint(recording.scenario)
    try:
        if serve:
            url = rec.serve_grpc(grpc_port=port or DEFAULT_PORT, default_blueprint=blueprint)
        else:
            rr.spawn(port=port or DEFAULT_PORT, default_blueprint=blueprint, recording=rec,
                     executable_path=rerun_executable())
        _name_recording(rec, recording)
        counts = convert(recording, rec, report=report)
        try:
            rec.flush(timeout_sec=math.inf if serve else SPAWN_FLUSH_TIMEOUT)
        except Exception:  # the SDK raises a plain error when the data could not be sent
            if serve:
                raise ViewerError("the gRPC server failed (see its messages above)") from None
            raise ViewerError(f"the Rerun viewer did not take the data within {SPAWN_FLUSH_TIMEOUT:g} s "
                             "(did it start? see its messages above): use --save FILE.rrd or --serve") from None
        samples = sum(counts["pose_samples"].values())
        if not serve:
            print(f"{recording.path}: sent to the Rerun viewer ({counts['ticks']} ticks, {samples} pose samples)")
            return
        print(f"{recording.path}: serving {counts['ticks']} ticks at {url}", flush=True)
        print(f"  connect a viewer:  rerun --connect {url}", flush=True)
        print("  from another machine: replace 127.0.0.1 by this machine's address (the server listens "
              "on every interface); Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            print("stopped", file=sys.stderr)
    finally:
        rec.disconnect()


def open_live(scenario: dict[str, Any], run_id: str, target: str) -> rr.RecordingStream:
    """The stream of a running co-simulation: ``target`` "spawn" (a local viewer) or an .rrd
    path that grows as the run goes; the layout is that of :func:`open_viewer`."""
    rr = import_rerun()
    rec = _stream(rr, f"live-{run_id}")
    blueprint = default_blueprint(scenario)
    if target == "spawn":
        rr.spawn(default_blueprint=blueprint, recording=rec, executable_path=rerun_executable())
    else:
        rec.save(target, default_blueprint=blueprint)
    rec.send_recording_name(f"{run_id} (live)")
    return rec


SCREENSHOT_SIZE = (1600, 1000)
VIEWER_START_TIMEOUT = 30.0   # s for the headless viewer to answer
SETTLE = 7.0                  # s after the viewer starts: its start-up notifications have faded
NO_ADAPTER = "No graphics adapter"
SHOT_ATTEMPTS = 3


def vulkan_driver_problem() -> str | None:
    """Why the headless viewer could not render here (no Vulkan loader or driver), or None."""
    import ctypes.util
    import glob
    import os

    if sys.platform.startswith("linux"):
        if not ctypes.util.find_library("vulkan"):
            return "no Vulkan loader (libvulkan.so.1; Debian: apt-get install mesa-vulkan-drivers)"
        icds = [f for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
                for f in glob.glob(os.path.join(d, "*.json"))]
        if not icds and not os.environ.get("VK_ICD_FILENAMES") and not os.environ.get("VK_DRIVER_FILES"):
            return "no Vulkan driver (Debian: apt-get install mesa-vulkan-drivers, which renders on the CPU)"
    return None


def screenshot(recording: Recording, png_path: Path, at: float | None = None,
               size: tuple[int, int] = SCREENSHOT_SIZE, report: str | None = None) -> dict[str, Any]:
    """Render the viewer with the default layout to a PNG: a headless ``rerun`` viewer (no
    display needed, but a Vulkan driver; Mesa's llvmpipe will do) opens the converted
    recording, its time cursor at ``at`` seconds of sim time (default: the last tick), and
    saves a screenshot of the whole window.  Returns the counts of :func:`save_rrd` plus
    ``png``, ``time``."""
    import_rerun()
    from rerun.experimental import ViewerClient

    end = max(recording.ticks - 1, 0) * recording.scenario["tc"]
    if at is not None and not 0.0 <= at <= end:
        raise ViewerError(f"--time must be within the recording's 0..{end:g} s, got {at:g}")
    problem = vulkan_driver_problem()
    if problem:
        raise ViewerError(f"cannot render a screenshot: {problem}")
    t = end if at is None else at
    png_path = Path(png_path).resolve()
    try:
        png_path.parent.mkdir(parents=True, exist_ok=True)
        png_path.open("wb").close()   # an unwritable path fails here, before the viewer starts
    except OSError as exc:
        raise ViewerError(f"{png_path}: cannot write: {exc.strerror or exc}") from None
    try:
        counts = _render(recording, png_path, t, size, report, ViewerClient)
    except BaseException:
        if png_path.exists() and png_path.stat().st_size == 0:
            png_path.unlink()   # the placeholder of the writability check
        raise
    counts.update(png=str(png_path), time=t)
    return counts


def _stop_group(proc: Any) -> None:
    """End the viewer and its children: the ``rerun`` next to the interpreter is a launcher
    that runs the real binary as a child, so the whole process group (its own session) goes."""
    import contextlib
    import os
    import signal
    import subprocess

    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    time.sleep(0.5)
    with contextlib.suppress(ProcessLookupError):   # whatever of the group did not stop
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _render(recording: Recording, png_path: Path, t: float, size: tuple[int, int], report: str | None,
            ViewerClient: Any) -> dict[str, Any]:
    import socket
    import subprocess
    import tempfile

    executable = rerun_executable() or "rerun"
    with tempfile.TemporaryDirectory(prefix="flowform-shot-") as tmp:
        rrd = Path(tmp) / "view.rrd"
        counts = save_rrd(recording, rrd, report=report)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        log = (Path(tmp) / "viewer.log").open("w+")
        started = time.monotonic()
        viewer = subprocess.Popen([executable, "--headless", "--port", str(port), "--hide-welcome-screen",
                                   "--window-size", f"{size[0]}x{size[1]}", "--memory-limit", "25%"],
                                  stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            client = None
            while client is None:
                if viewer.poll() is not None:
                    log.seek(0)
                    text = log.read()
                    why = "no Vulkan adapter to render with" if NO_ADAPTER in text else \
                        f"exit code {viewer.returncode}"
                    raise ViewerError(f"the headless Rerun viewer did not start ({why})")
                if time.monotonic() - started > VIEWER_START_TIMEOUT:
                    raise ViewerError(f"the headless Rerun viewer did not answer within {VIEWER_START_TIMEOUT:g} s")
                try:
                    candidate = ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
                    candidate.get_state()
                    client = candidate
                except Exception:   # not listening yet
                    time.sleep(0.2)
            try:
                client.open(str(rrd))
                while client.get_state().loading:
                    time.sleep(0.2)
                client.set_time("sim_time", duration=t, play_state="paused")
                time.sleep(max(0.5, SETTLE - (time.monotonic() - started)))
                for attempt in range(SHOT_ATTEMPTS):   # a busy machine can miss the SDK's 15 s deadline
                    try:
                        client.save_screenshot(str(png_path))
                        break
                    except Exception:
                        if attempt == SHOT_ATTEMPTS - 1:
                            raise
            except ViewerError:
                raise
            except Exception as exc:   # the SDK's errors are plain RuntimeErrors and the like
                raise ViewerError(f"the headless Rerun viewer failed: {str(exc).splitlines()[0]}") from None
        finally:
            _stop_group(viewer)
            log.close()
    if not png_path.stat().st_size:
        raise ViewerError("the headless Rerun viewer wrote no screenshot")
    return counts
