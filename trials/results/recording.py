"""Every raw sensor sample of a lab episode, in Parquet files beside the log, so that a day's
trials can be analysed and the twin fitted to them.

``OUT/recordings/OBJECT-METHOD-EPISODE/`` holds one file per device (the README has the schema):

* ``fsr.parquet``: every line the FSR driver accepted (seq, device ms, host time, counts);
* ``wrench.parquet``: every FT300 frame (host time, force N, torque N m);
* ``arm.parquet``: the TCP pose and joints, from ur_rtde's own file recording, which writes the
  latest package once a cycle on a thread of its own (``t_controller_s`` is the controller's
  clock, ``host_minus_controller_s`` in the file's metadata turns it into host time within a
  cycle or two; ``missed`` counts packages missing between its first and last row, ``repeated``
  the rows that wrote a package again, which are dropped);
* ``gripper.parquet``: every status the gripper driver read (width, object status, fault).

Host times are ``time.monotonic()`` (the arm's rows carry the controller's clock instead); each file's metadata has ``epoch_minus_monotonic_s`` to
turn them into wall-clock time. The devices are tapped, so a sample a probe discards is recorded
too."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from drivers.errors import InputError

FILES = ("fsr", "wrench", "arm", "gripper")


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


class ArmRecording:
    """The arm's own recording (``UR5.start_recording``: ur_rtde's file recording, a row per
    cycle of its recorder thread), read back into the episode's Parquet file, one row per
    package recorded."""

    COLUMNS = ("t_controller_s", "x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad", *(f"q{k}_rad" for k in range(6)))

    def __init__(self, arm, csv_path: Path, rate_hz: float = 125.0):
        self.arm, self.path, self.period = arm, csv_path, 1.0 / rate_hz

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.arm.start_recording(self.path)
        self.t_host_start = time.monotonic()  # about when the first row was sent (within a cycle or two)

    def stop(self) -> None:
        self.arm.stop_recording()

    def table(self):
        """(the rows as a table, one per package; the packages missing from it; the rows that
        repeated a package; host minus controller time); the CSV is removed once read."""
        pa, _ = _pa()
        from pyarrow import csv

        try:
            t = csv.read_csv(self.path)
        except (OSError, pa.ArrowInvalid) as e:
            raise InputError(f"{self.path}: the arm's RTDE recording cannot be read ({e})") from e
        want = ["timestamp", *(f"actual_TCP_pose_{k}" for k in range(6)), *(f"actual_q_{k}" for k in range(6))]
        missing = [c for c in want if c not in t.column_names]
        if missing:
            raise InputError(f"{self.path}: the arm's RTDE recording has no column {', '.join(missing)}")
        out = pa.table({new: t.column(old).cast(pa.float64()) for new, old in zip(self.COLUMNS, want)})
        ts = np.asarray(out.column("t_controller_s"))
        # The recorder samples the latest package on its own clock: a package can come twice.
        fresh = np.r_[True, np.diff(ts) > 0.5 * self.period] if len(ts) else np.zeros(0, bool)
        repeated = int((~fresh).sum())
        out, ts = out.filter(pa.array(fresh)), ts[fresh]
        missed = int(np.sum(np.maximum(np.round(np.diff(ts) / self.period) - 1, 0))) if len(ts) > 1 else 0
        self.path.unlink()
        return out, missed, repeated, (self.t_host_start - float(ts[0])) if len(ts) else None


class SensorRecorder:
    """Taps the FSR, the wrist wrench and the gripper, and has the arm record itself, from
    ``start()`` to ``stop()``; ``write()`` writes the Parquet files into ``directory`` and returns
    what is noted in the episode's record."""

    def __init__(self, devices, directory: Path, rtde_hz: float = 125.0):
        self.devices, self.directory = devices, directory
        self.fsr: list = []
        self.wrench: list = []
        self.gripper: list = []
        self.arm: ArmRecording | None = None
        self.offset = time.time() - time.monotonic()
        self._taps = [(devices.fsr, self.fsr.append), (devices.wrench, self.wrench.append),
                      (devices.gripper, self.gripper.append)]
        self._taps = [(d, fn) for d, fn in self._taps if hasattr(d, "add_tap")]
        if hasattr(devices.arm, "start_recording"):
            self.arm = ArmRecording(devices.arm, directory / "arm-rtde.csv", rtde_hz)

    def start(self) -> None:
        for dev, fn in self._taps:
            dev.add_tap(fn)
        if self.arm is not None:
            self.arm.start()

    def stop(self) -> None:
        for dev, fn in self._taps:
            dev.remove_tap(fn)
        if self.arm is not None:
            self.arm.stop()

    def write(self) -> dict:
        pa, pq = _pa()
        directory = self.directory
        directory.mkdir(parents=True, exist_ok=True)
        meta = {"epoch_minus_monotonic_s": self.offset}
        tables = {}
        channels = len(self.fsr[0].counts) if self.fsr else getattr(self.devices.fsr, "channels", 2)
        tables["fsr"] = pa.table({
            "seq": pa.array([s.seq for s in self.fsr], pa.int64()),
            "t_device_s": pa.array([s.t_device_s for s in self.fsr], pa.float64()),
            "t_host_s": pa.array([s.t_host_s for s in self.fsr], pa.float64()),
            "t_sampled_s": pa.array([s.t_sampled_s for s in self.fsr], pa.float64()),
            **{f"ch{k}": pa.array([s.counts[k] for s in self.fsr], pa.int16()) for k in range(channels)}})
        w = np.array([(s.t, *s.force, *s.torque) for s in self.wrench], float).reshape(-1, 7)
        tables["wrench"] = pa.table({name: pa.array(w[:, i], pa.float64())
                                     for i, name in enumerate(("t_host_s", "fx_n", "fy_n", "fz_n", "mx_nm", "my_nm", "mz_nm"))})
        missed = repeated = clock = None
        if self.arm is not None:
            tables["arm"], missed, repeated, clock = self.arm.table()
        g = self.gripper
        tables["gripper"] = pa.table({
            "t_host_s": pa.array([r.t for r in g], pa.float64()),
            "width_m": pa.array([r.width_m for r in g], pa.float64()),
            "object_detected": pa.array([r.object_detected for r in g], pa.bool_()),
            "object_status": pa.array([r.object_status for r in g], pa.int8()),
            "position_counts": pa.array([r.position_counts for r in g], pa.int16()),
            "fault": pa.array([r.fault for r in g], pa.string())})
        extra = {"arm": {"missed": missed, "repeated": repeated, "rate_hz": 1.0 / self.arm.period,
                         "host_minus_controller_s": clock}} \
            if self.arm else {}
        for name, t in tables.items():
            m = {**meta, **extra.get(name, {})}
            pq.write_table(t.replace_schema_metadata({"dagrd": json.dumps(m)}), directory / f"{name}.parquet")
        return {"samples": {name: t.num_rows for name, t in tables.items()}, "arm_missed_packages": missed}


def read_recording(directory: Path) -> dict:
    """The files of one episode's recording: name -> (pyarrow table, its metadata)."""
    pa, pq = _pa()
    out = {}
    for name in FILES:
        p = directory / f"{name}.parquet"
        if p.exists():
            t = pq.read_table(p)
            out[name] = (t, json.loads((t.schema.metadata or {}).get(b"dagrd", b"{}")))
    if not out:
        raise InputError(f"{directory}: no recording (no fsr/wrench/arm/gripper .parquet files)")
    return out
