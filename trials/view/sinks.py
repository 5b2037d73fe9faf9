"""Where a trial's episode recordings go: a viewer spawned on this display, an .rrd file that
each finished episode is merged into, and a web viewer served from rerun's own server process
(bound to one address: rerun's Python API has none)."""

from __future__ import annotations

import atexit
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import quote

from drivers.errors import DagrdError, InputError

from trials.view.episode import _rr


def rerun_command(option: str) -> str:
    """The ``rerun`` command of the installed rerun-sdk (beside this Python, else on PATH)."""
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        raise InputError(f"{option}: the rerun command is not installed (pip install 'dagrd[view]')")
    return exe


class _ViewServer:
    """``rerun --serve-web`` in a child process, bound to ``host``: rerun's Python API has no bind
    address (its serve_grpc and serve_web_viewer listen on every interface, which on a lab
    network hands the robot's live data to anyone), its command line has ``--bind``. Ended when
    this process exits."""

    START_S = 20.0

    def __init__(self, host: str):
        exe = rerun_command("--view-serve")
        self.proc = subprocess.Popen([exe, "--serve-web", "--bind", host, "--port", "0", "--web-viewer-port", "0"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "RUST_LOG": "info", "NO_COLOR": "1"},
                                     start_new_session=True)  # its group: the rerun script runs the binary as a child
        atexit.register(self.close)
        grpc = web = None
        deadline = time.monotonic() + self.START_S
        while (grpc is None or web is None) and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            line = re.sub(r"\x1b\[[0-9;]*m", "", line)
            if m := re.search(r"Listening for gRPC connections on (\S+):(\d+)", line):
                grpc = int(m.group(2))
            if m := re.search(r"Hosting a web-viewer at http://(\S+):(\d+)", line):
                web = int(m.group(2))
        if grpc is None or web is None:
            self.close()
            raise InputError(f"--view-serve: rerun did not start serving on {host} within {self.START_S:g} s")
        threading.Thread(target=self.proc.stderr.read, daemon=True).start()  # its log must not fill the pipe
        near = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        self.grpc_url = f"rerun+http://{near}:{grpc}/proxy"
        self.web_url = f"http://{near}:{web}/?url={quote(self.grpc_url, safe=':/')}"

    def close(self) -> None:
        """End the server's whole process group (the rerun script and the viewer binary it runs)."""
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            self.proc.poll()  # reap the script
            try:
                os.killpg(self.proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.02)
        os.killpg(self.proc.pid, signal.SIGKILL)


class ViewSinks:
    """Where a trial's episode recordings go: a spawned viewer (``spawn``), an .rrd file
    (``save``: each episode appended as it ends, so an interrupted trial keeps what it showed)
    and a gRPC server with a web viewer (``serve``) on ``host``: this machine only unless told."""

    def __init__(self, *, spawn: bool = False, save: str | Path | None = None, serve: bool = False,
                 host: str = "127.0.0.1", echo=print):
        self.rr = _rr()
        self.save = Path(save) if save else None
        self.spawn, self.serve, self.echo = spawn, serve, echo
        self._url: str | None = None
        self._server = None
        if self.save is not None:
            if self.save.is_dir():
                raise InputError(f"--view-save: {self.save} is a directory; name the .rrd file to write")
            self.save.parent.mkdir(parents=True, exist_ok=True)
        if spawn:
            if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise InputError("--view: no display to open the viewer on; use --view-save FILE.rrd "
                                 "(open it later with `rerun FILE.rrd`) or --view-serve (a browser)")
            self.rr.spawn(connect=False)
            self._url = "rerun+http://127.0.0.1:9876/proxy"
        if serve:
            self._server = _ViewServer(host)
            self._url = self._server.grpc_url
            self.echo(f"view: open {self._server.web_url} in a browser"
                      + (" on this machine" if host in ("127.0.0.1", "localhost", "::1") else ""))

    def hold(self) -> None:
        """Keep serving (``serve``) until the person watching presses Enter: the server ends with this process."""
        if self._server is None:
            return
        try:
            input("view: still serving; press Enter to stop ")
        except EOFError:  # nobody at a terminal to press it
            pass

    def open(self, name: str):
        """A recording stream for one episode, connected to every sink."""
        rr = self.rr
        stream = rr.RecordingStream("dagrd", recording_id=name.replace(":", "-") + f"-{time.time_ns()}")
        sinks = []
        if self.save is not None:
            sinks.append(rr.FileSink(str(self._part())))
        if self._url is not None:
            sinks.append(rr.GrpcSink(self._url))
        stream.set_sinks(*sinks)
        stream.send_recording_name(name)
        return stream

    def _part(self) -> Path:
        return self.save.with_name(self.save.name + ".part")

    def close(self, stream) -> None:
        """End one episode's recording; with ``save``, append it to the file."""
        stream.flush()
        stream.disconnect()
        if self.save is not None:
            part = self._part()
            if not self.save.exists():
                part.replace(self.save)
                return
            # An .rrd is one stream with its own manifest: bytes appended after it made a file that
            # `rerun rrd verify` rejects ("chunk IDs don't align"); rerun's merge keeps each
            # episode's recording apart in one file. Written aside, then renamed over: an
            # interrupted trial keeps every episode it finished.
            merged = self.save.with_name(self.save.name + ".merged")
            r = subprocess.run([rerun_command("--view-save"), "rrd", "merge", str(self.save), str(part), "-o", str(merged)],
                               capture_output=True, text=True)
            if r.returncode != 0:
                raise DagrdError(f"--view-save: rerun could not add the episode to {self.save} "
                                  f"({r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}); "
                                  f"it is kept in {part}")
            merged.replace(self.save)
            part.unlink()
