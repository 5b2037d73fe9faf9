"""A UR controller on the wire: the RTDE server (TCP 30004, protocol 2), the dashboard server
(29999) with a CB3's replies, the script port (30003) and a control channel (30200, JSON lines)
through which tests and the virtual lab inject faults and read what the controller saw.

Every server binds one loopback address, so several controllers run at once on 127.0.0.x with
the standard ports. ur_rtde's constructors hold the GIL for their whole run: a client in the same
Python process as these servers deadlocks, so they run in a process of their own
(``python -m drivers.emulated.ur_servers``, or ``ControllerProcess``).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import socketserver
import struct
import sys
import threading
import time

from . import rtde_wire as w
from .ur_controller import (NORMAL, PLAYING, PROTECTIVE_STOP, SAFETY_NAMES, STOPPING_MODES, VERSION, URController)

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, CONTROL_PORT = 30004, 29999, 30003, 30200
MAX_HZ = 125.0  # a CB3 sends at most one package a cycle


def unused_loopback() -> str:
    """A loopback address whose RTDE port nobody listens on (127.0.0.0/8 is all local)."""
    import os

    for k in range(1, 4000):
        address = f"127.{1 + os.getpid() % 250}.{200 + k // 250}.{k % 250 + 1}"
        with socket.socket() as s:
            try:
                s.bind((address, RTDE_PORT))
                return address
            except OSError:
                continue
    raise RuntimeError("no free loopback address for a UR controller emulator")


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, address, handler, lab: "EmulatedController"):
        self.lab = lab
        super().__init__(address, handler)


class _RTDESession(socketserver.BaseRequestHandler):
    """One RTDE client: its recipes, its start/pause state, the inputs it holds."""

    def setup(self):
        self.lab: EmulatedController = self.server.lab
        self.ctl = self.lab.controller
        self.outputs: list[tuple] = []  # (variable readers, cycles per package, package writer)
        self.inputs: dict[int, tuple[list[str], list[str]]] = {}
        self.started = False
        self.send_lock = threading.Lock()
        self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.lab.sessions.add(self)

    def finish(self):
        self.lab.sessions.discard(self)
        with self.ctl.lock:
            self.lab.release_inputs(self)

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.request.sendall(data)

    def handle(self):
        framer = w.Framer()
        while True:
            try:
                data = self.request.recv(65536)
            except OSError:
                return
            if not data:
                return
            try:
                packages = framer.feed(data)
            except w.ProtocolError as e:
                self.ctl.log("rtde client dropped", why=str(e))
                return
            for p in packages:
                self._answer(p)

    def _answer(self, p: w.Package) -> None:
        if p.kind == w.REQUEST_PROTOCOL_VERSION:
            version = struct.unpack(">H", p.payload[:2])[0] if len(p.payload) >= 2 else 0
            self.send(w.encode(p.kind, bytes([version in (1, 2)])))
        elif p.kind == w.GET_URCONTROL_VERSION:
            self.send(w.encode(p.kind, struct.pack(">4I", *VERSION)))
        elif p.kind == w.SETUP_OUTPUTS:
            self._setup_outputs(p.payload)
        elif p.kind == w.SETUP_INPUTS:
            self._setup_inputs(w.parse_names(p.payload))
        elif p.kind == w.START:
            self.started = True
            self.send(w.encode(p.kind, b"\x01"))
        elif p.kind == w.PAUSE:
            self.started = False
            self.send(w.encode(p.kind, b"\x01"))
        elif p.kind == w.DATA_PACKAGE:
            self._data(p.payload)

    def _setup_outputs(self, payload: bytes) -> None:
        (hz,) = struct.unpack(">d", payload[:8])
        names = w.parse_names(payload[8:])
        types = [w.OUTPUTS.get(n, "NOT_FOUND") for n in names]
        ok = names and "NOT_FOUND" not in types and 0 < hz <= MAX_HZ
        if ok:
            self.outputs.append(([self.ctl.output_reader(n) for n in names], max(1, round(MAX_HZ / hz)),
                                 w.data_package_writer(len(self.outputs) + 1, types)))
        self.ctl.log("rtde outputs", variables=len(names), hz=hz, accepted=bool(ok))
        self.send(w.encode(w.SETUP_OUTPUTS, bytes([len(self.outputs) if ok else 0]) + ",".join(types).encode()))

    def _setup_inputs(self, names: list[str]) -> None:
        with self.ctl.lock:
            held = self.lab.held_inputs(self)
            types = ["IN_USE" if n in held else w.INPUTS.get(n, "NOT_FOUND") for n in names]
            ok = names and not {"IN_USE", "NOT_FOUND"} & set(types)
            if ok:
                rid = len(self.inputs) + 1
                self.inputs[rid] = (names, types)
        self.ctl.log("rtde inputs", variables=names, accepted=bool(ok))
        self.send(w.encode(w.SETUP_INPUTS, bytes([rid if ok else 0]) + ",".join(types).encode()))

    def _data(self, payload: bytes) -> None:
        recipe = self.inputs.get(payload[0]) if payload else None
        if recipe is None or not self.started:
            why = "not started" if recipe else f"unknown input recipe {payload[:1].hex()}"
            self.send(w.text_message(f"data package ignored: {why}", level=w.WARNING))
            return
        names, types = recipe
        try:
            values = w.unpack_values(types, payload[1:])
        except (w.ProtocolError, struct.error) as e:
            self.send(w.text_message(str(e), level=w.ERROR))
            return
        with self.ctl.lock:
            self.ctl.set_inputs(dict(zip(names, values)))

    def output_package(self, cycle: int) -> bytes | None:
        """This cycle's data packages for this client (one per recipe due), or None."""
        if not self.started:
            return None
        out = b"".join(write([read() for read in readers]) for readers, every, write in self.outputs
                       if cycle % every == 0)
        return out or None


# The CB3 dashboard's replies, as ur_rtde's DashboardClient and our driver read them.
def _dashboard_reply(lab: "EmulatedController", line: str) -> str:
    ctl, cmd = lab.controller, line.strip()
    with ctl.lock:
        if cmd == "robotmode":
            return "Robotmode: RUNNING"
        if cmd == "safetymode":
            return f"Safetymode: {SAFETY_NAMES[ctl.safety_mode]}"
        if cmd == "unlock protective stop":
            return ctl.unlock_protective_stop()
        if cmd == "close safety popup":
            return "closing safety popup"
        if cmd == "play":  # plays the loaded program: a script sent to 30003 is none, and none loads here
            return "Failed to execute: play"
        if cmd == "stop":  # a stopped program stops again without complaint
            ctl.end_program("dashboard stop")
            return "Stopped"
        if cmd.startswith("load "):
            return f"File not found: {cmd[5:]}"
        if cmd == "programState":
            return f"{'PLAYING' if ctl.runtime_state == PLAYING else 'STOPPED'} {ctl.loaded_program}"
        if cmd == "running":
            return f"Program running: {'true' if ctl.runtime_state == PLAYING else 'false'}"
        if cmd == "PolyscopeVersion":
            return "URSoftware {}.{}.{}.{} (Mar 09 2022)".format(*VERSION)
        if cmd == "get robot model":
            return "UR5"
        if cmd == "get serial number":
            return "2017300000"
        if cmd in ("power on", "brake release", "power off"):
            return {"power on": "Powering on", "brake release": "Brake releasing", "power off": "Powering off"}[cmd]
        if cmd == "quit":
            return "Disconnected"
    return f"could not understand: '{cmd}'"


class _DashboardSession(socketserver.StreamRequestHandler):
    def handle(self):
        lab = self.server.lab
        lab.sessions.add(self)
        try:
            self.wfile.write(b"Connected: Universal Robots Dashboard Server\n")
            for raw in self.rfile:
                line = raw.decode(errors="replace")
                lab.controller.log("dashboard", command=line.strip())
                self.wfile.write((_dashboard_reply(lab, line) + "\n").encode())
                if line.strip() == "quit":
                    return
        except OSError:
            return
        finally:
            lab.sessions.discard(self)


class _ScriptSession(socketserver.BaseRequestHandler):
    """The script port: a program is complete when a top-level ``end`` closes its ``def``."""

    def handle(self):
        lab = self.server.lab
        lab.sessions.add(self)
        buf = ""
        try:
            while data := self.request.recv(65536):
                buf += data.decode(errors="replace")
                while (end := _program_end(buf)) is not None:
                    with lab.controller.lock:
                        lab.controller.upload(buf[:end])
                    buf = buf[end:]
        except OSError:
            return
        finally:
            lab.sessions.discard(self)


def _program_end(text: str) -> int | None:
    pos = 0
    for line in text.splitlines(keepends=True):
        pos += len(line)
        if line.rstrip("\r\n") == "end" and line.endswith("\n"):
            return pos
    return None


class _ControlSession(socketserver.StreamRequestHandler):
    def handle(self):
        for raw in self.rfile:
            try:
                req = json.loads(raw)
                reply = {"ok": True, **(self.server.lab.control(req) or {})}
            except Exception as e:  # a bad request must not kill the channel: it is answered
                reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            self.wfile.write((json.dumps(reply) + "\n").encode())


class EmulatedController:
    """The servers around one ``URController`` on ``address``, and the thread that runs its
    cycle and sends every RTDE client its packages. ``close()`` stops it all."""

    def __init__(self, address: str = "127.0.0.1", controller: URController | None = None, *,
                 ports=(RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, CONTROL_PORT)):
        self.address = address
        self.controller = controller or URController()
        self.sessions: set = set()
        self._held: dict[int, set[str]] = {}
        self._quiet_until = 0.0
        handlers = (_RTDESession, _DashboardSession, _ScriptSession, _ControlSession)
        self.servers = [_Server((address, port), h, self) for port, h in zip(ports, handlers)]
        self.ports = dict(zip(("rtde", "dashboard", "script", "control"), (s.server_address[1] for s in self.servers)))
        self._quit = threading.Event()
        self._threads = [threading.Thread(target=s.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True,
                                          name=f"UR emulator {address}:{s.server_address[1]}") for s in self.servers]
        self._threads.append(threading.Thread(target=self._run, daemon=True, name=f"UR emulator {address} cycle"))
        for t in self._threads:
            t.start()

    # ----- inputs held by RTDE clients (IN_USE across connections) -------------------------------
    def held_inputs(self, me) -> set[str]:
        return {n for s in list(self.sessions) if s is not me and isinstance(s, _RTDESession)
                for names, _ in s.inputs.values() for n in names}

    def release_inputs(self, session) -> None:
        session.inputs.clear()

    # ----- the cycle ------------------------------------------------------------------------------
    def _run(self) -> None:
        ctl, period, k = self.controller, self.controller.period, 0
        nxt = time.monotonic()
        while not self._quit.is_set():
            ctl.cycle()
            if time.monotonic() >= self._quiet_until:
                for s in [s for s in list(self.sessions) if isinstance(s, _RTDESession)]:
                    with ctl.lock:
                        pkg = s.output_package(k)
                    if pkg:
                        try:
                            s.send(pkg)
                        except OSError:
                            self._drop(s)
            k += 1
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -10 * period:
                # far behind (a suspended process, a loaded machine): start afresh, never burst; the
                # cycles not run are not controller time (the watchdog's clock)
                ctl.log("emulator paused", behind_s=-delay)
                nxt = time.monotonic()
            elif delay > 0:
                self._quit.wait(delay)

    def _drop(self, session) -> None:
        try:
            session.request.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sessions.discard(session)

    # ----- the control channel -------------------------------------------------------------------
    def control(self, req: dict) -> dict | None:
        ctl, op = self.controller, req["op"]
        with ctl.lock:
            if op == "state":
                return self.state()
            if op == "arrivals":  # commands as they arrived on the wire, since a time
                return {"arrivals": [a for a in ctl.arrivals if a[0] >= req.get("since", 0.0)]}
            if op == "events":
                return {"events": [dict(t=e.t, what=e.what, **e.detail) for e in ctl.events
                                   if e.t >= req.get("since", 0.0)]}
            if op == "protective_stop":
                ctl.set_safety_mode(PROTECTIVE_STOP)
            elif op == "safety_mode":
                ctl.set_safety_mode(int(req["mode"]))
            elif op == "kill_script":
                ctl.end_program("killed (injected)")
            elif op == "unlock_delay":
                ctl.unlock_delay_s = float(req["s"])
            elif op == "plant_fault":
                ctl.plant.fault = str(req["why"])
            elif op == "stall":
                ctl.plant.stalled = bool(req.get("on", True))
            elif op == "silence":  # the controller stops sending RTDE packages (a hang)
                self._quiet_until = time.monotonic() + float(req["s"])
            elif op != "drop":
                raise ValueError(f"unknown op {op!r} (state, arrivals, events, protective_stop, safety_mode, kill_script, "
                                 "unlock_delay, plant_fault, stall, silence, drop)")
        if op == "drop":
            kinds = {"rtde": _RTDESession, "dashboard": _DashboardSession, "script": _ScriptSession}
            link = req.get("link", "rtde")
            dropped = [s for s in list(self.sessions) if link == "all" or isinstance(s, kinds[link])]
            for s in dropped:
                self._drop(s)
            ctl.log("links dropped", link=link, count=len(dropped))
            return {"dropped": len(dropped)}
        return None

    def state(self) -> dict:
        ctl = self.controller
        s = ctl.script
        return {"runtime_state": ctl.runtime_state, "safety_mode": SAFETY_NAMES[ctl.safety_mode],
                "script_starts": ctl.script_starts, "watchdog": list(s.watchdog) if s and s.watchdog else None,
                "pose": ctl.plant.pose(), "q": ctl.plant.q(), "moving": ctl.plant.moving(), "teach": ctl.teach,
                "sessions": sorted(type(x).__name__ for x in self.sessions),
                "commands": ctl.commands[-200:], "arrivals": ctl.arrivals[-200:], "time": ctl.clock(),
                "normal": ctl.safety_mode == NORMAL, "stopped_by_safety": ctl.safety_mode in STOPPING_MODES}

    def close(self) -> None:
        self._quit.set()
        for s in self.servers:
            s.shutdown()
            s.server_close()
        for s in list(self.sessions):
            self._drop(s)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="A UR5 (CB3) controller on the wire: RTDE 30004, dashboard 29999, "
                                             "script 30003, control channel 30200, all on --address.")
    ap.add_argument("--address", default="127.0.0.1")
    ap.add_argument("--unlock-delay-s", type=float, default=5.0)
    ap.add_argument("--tcp-offset-m", type=float, default=0.0, help="the TCP along the flange's z")
    ap.add_argument("--exit-with-stdin", action="store_true", help="exit when standard input closes")
    args = ap.parse_args(argv)
    from .ur5_plant import UR5Plant

    lab = EmulatedController(args.address, URController(UR5Plant(tcp_offset=args.tcp_offset_m),
                                                        unlock_delay_s=args.unlock_delay_s))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    if args.exit_with_stdin:  # the parent holds the other end: its death ends this process too
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print(json.dumps({"ready": True, "address": args.address, "ports": lab.ports}), flush=True)
    done.wait()
    lab.close()


if __name__ == "__main__":
    main()
