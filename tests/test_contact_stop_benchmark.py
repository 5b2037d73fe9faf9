"""A short run of benchmarks/contact_stop.py as a correctness test: every press stops the sweep
through the real FSR reader, UR5 adapter and executor, and the FT300 reader loses no frame.
(Its latency figures are printed, not asserted: CI machines are not the lab PC.)"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_press_stops_the_sweep_and_no_ft300_frame_is_lost():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "contact_stop.py"), "--trials", "4",
                        "--minutes", "0.05"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "missed 0" in r.stdout and "lost 0, bad 0, overruns 0" in r.stdout
