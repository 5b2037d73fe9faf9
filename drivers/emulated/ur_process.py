"""The controller emulator in a process of its own, and its control channel.

ur_rtde's constructors hold the GIL while they connect: an emulator in the client's process
would stand still and the constructor would wait for it forever. So whoever drives the real
client against the emulator starts it here, as ``python -m drivers.emulated.ur_servers``.
"""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import time


class ControlChannel:
    """The controller emulator's control channel (TCP 30200 on its address, JSON lines):
    faults, its state, its event log."""

    def __init__(self, address: str, port: int = 30200, timeout_s: float = 10.0):
        self.address = address
        self._sock = socket.create_connection((address, port), timeout=timeout_s)
        self._file = self._sock.makefile("rw")

    def call(self, op: str, **args) -> dict:
        self._file.write(json.dumps({"op": op, **args}) + "\n")
        self._file.flush()
        reply = json.loads(self._file.readline())
        if not reply.pop("ok"):
            raise RuntimeError(f"UR controller emulator at {self.address}: {reply['error']}")
        return reply

    def state(self) -> dict:
        return self.call("state")

    def events(self, what: str | None = None, since: float = 0.0) -> list[dict]:
        return [e for e in self.call("events", since=since)["events"] if what is None or e["what"] == what]

    def wait_for(self, predicate, timeout_s: float = 5.0, what: str = "the condition") -> dict:
        """Poll the state until ``predicate(state)`` holds; returns that state."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise TimeoutError(f"UR controller emulator at {self.address}: {what} did not happen within "
                                   f"{timeout_s} s (state {st})")
            time.sleep(0.01)

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


class PeerProcess:
    """An emulated peer in a process of its own: started with ``--exit-with-stdin`` (so that it
    ends with whoever started it), ready once it prints a JSON line on stdout; its stderr goes to
    ``log`` (a file opened for writing and reading)."""

    def __init__(self, cmd: list[str], what: str, log, timeout_s: float):
        self.what, self._log = what, log
        # One BLAS thread: the peer shares the machine with the trial it serves, whose numpy work
        # is small arrays; a pool of spinning BLAS threads only takes cores from both.
        env = {**os.environ, **{v: os.environ.get(v, "1") for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}}
        self.proc = subprocess.Popen([*cmd, "--exit-with-stdin"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=log, text=True, env=env)
        self.ready = self._ready_line(timeout_s)

    def _ready_line(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self._log.flush()
                self._log.seek(0)
                raise RuntimeError(f"{self.what} exited with {self.proc.returncode}: {self._log.read().strip()[-800:]}")
            if select.select([self.proc.stdout], [], [], 0.1)[0]:
                line = self.proc.stdout.readline()
                if line.startswith("{"):
                    return json.loads(line)
        self.proc.kill()
        raise RuntimeError(f"{self.what} was not ready within {timeout_s} s")

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self._log):
            f.close()


class ControllerProcess(ControlChannel):
    """``ControllerProcess("127.0.0.5")`` starts an emulated UR5 controller there and waits until
    it listens; ``call(op, **args)`` speaks to its control channel (faults, state, events)."""

    def __init__(self, address: str = "127.0.0.1", *, unlock_delay_s: float = 5.0, tcp_offset_m: float = 0.0,
                 start_timeout_s: float = 20.0):
        self.address = address
        cmd = [sys.executable, "-m", "drivers.emulated.ur_servers", "--address", address,
               "--unlock-delay-s", str(unlock_delay_s), "--tcp-offset-m", str(tcp_offset_m)]
        self.peer = PeerProcess(cmd, f"UR controller emulator at {address}", tempfile.TemporaryFile("w+"),
                                start_timeout_s)
        self.proc = self.peer.proc
        self.ports = self.peer.ready["ports"]
        super().__init__(address, self.ports["control"])

    def close(self) -> None:
        super().close()
        self.peer.stop(5.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
