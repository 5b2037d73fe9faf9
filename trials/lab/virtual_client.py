"""The trial's side of a virtual lab (``trials.lab.virtual``): its channel, its cameras as
RealSense recordings, the operator it stands in for, and starting one in a process of its own
(what ``--backend emulated`` does for its run)."""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

from drivers.emulated.ur_process import PeerProcess
from drivers.interfaces import DeviceError
from drivers.realsense import RecordingPerCaptureCamera

START_TIMEOUT_S = 120.0  # building the twin and its meshes takes a while on a loaded machine


class VirtualLabClient:
    """JSON lines to the virtual lab at ``control`` (``address:port``)."""

    def __init__(self, control: str, timeout_s: float = 60.0):
        host, port = control.rsplit(":", 1)
        self.control = control
        try:
            self._sock = socket.create_connection((host, int(port)), timeout=timeout_s)
        except OSError as e:
            raise DeviceError(f"virtual lab at {control}: no answer ({e}); is `dagrd lab emulate` running?") from e
        self._file = self._sock.makefile("rw")

    def call(self, op: str, **args) -> dict:
        try:
            self._file.write(json.dumps({"op": op, **args}) + "\n")
            self._file.flush()
            line = self._file.readline()
        except OSError as e:
            raise DeviceError(f"virtual lab at {self.control}: {op} failed ({e})") from e
        if not line:
            raise DeviceError(f"virtual lab at {self.control}: it closed the channel during {op} (did it stop?)")
        reply = json.loads(line)
        if not reply.pop("ok"):
            raise DeviceError(f"virtual lab at {self.control}: {op}: {reply['error']}")
        return reply

    def cameras(self) -> list[RecordingPerCaptureCamera]:
        n = self.call("state")["cameras"]
        return [RecordingPerCaptureCamera(f"virtual lab camera {k}",
                                          lambda k=k: self.call("capture", camera=k)["recording"]) for k in range(n)]

    def close(self) -> None:
        self._sock.close()


class VirtualLabOperator:
    """The operator's prompts, answered by the virtual lab: it places and moves the object as
    asked and judges the lift by the object's height, as a person watching would."""

    def __init__(self, client: VirtualLabClient, echo=print):
        self.client, self.echo = client, echo
        self.last_rise_m: float | None = None  # the object's rise its last lift judgement saw

    def confirm(self, text: str) -> bool:
        self.echo(text)
        return True

    def place_object(self, name: str) -> None:
        self.client.call("place")

    def perturb(self, d, pivot_xy) -> None:
        self.client.call("perturb", d=[float(v) for v in d], pivot=[float(v) for v in pivot_xy])

    def free_perturbation(self) -> None:
        self.client.call("free_perturbation")

    def measure_perturbation(self) -> tuple[float, float, float]:
        return tuple(self.client.call("measure_perturbation")["d"])

    def judge_lift(self) -> bool:
        judged = self.client.call("judge_lift")
        self.last_rise_m = judged["rise_m"]
        return judged["lifted"]


class VirtualLabProcess:
    """``dagrd lab emulate`` in a child process; ``lab_toml`` once it is ready."""

    def __init__(self, object_name: str, directory, *, seed: int = 0, speedup: float = 4.0):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "trials.cli", "lab", "emulate", "--out", str(self.directory), "--object",
               object_name, "--seed", str(seed), "--speedup", str(speedup)]
        try:
            self.peer = PeerProcess(cmd, "virtual lab (`dagrd lab emulate`)",
                                    open(self.directory / "virtual-lab.log", "w+"), START_TIMEOUT_S)
        except RuntimeError as e:
            raise DeviceError(str(e)) from None
        self.state = self.peer.ready
        self.lab_toml = Path(self.state["lab_toml"])

    def close(self) -> None:
        self.peer.stop(10.0)
