"""The test suite under stress: run it several times in a row while another process keeps one
core busy (a plain Python busy loop, started and stopped here), or started from a background
shell (its own session, no terminal, standard input closed), and report each run's result and
time. A red run here means a defect somewhere: in the code, or in a test that a busy machine
can fail.

Usage: ``python benchmarks/suite_stress.py [--runs 5] [--mode busy|background|quiet]
[-- PYTEST ARGS]``; the default pytest arguments are the README's (``-q``). Exit status 1 if any
run failed.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

BUSY = "while True:\n    pass\n"


def run_once(pytest_args: list[str], mode: str, log=None) -> tuple[int, float, str]:
    cmd = [sys.executable, "-m", "pytest", *pytest_args]
    if mode == "background":  # as `nohup ... &` from a shell: a new session, no terminal, no stdin
        cmd = ["setsid", *cmd]
    t0 = time.monotonic()
    p = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    last = [line for line in p.stdout.splitlines() if re.search(r"\d+ (passed|failed)", line)]
    bad = [line for line in p.stdout.splitlines() if line.startswith(("FAILED tests/", "ERROR tests/"))]
    if p.returncode != 0 and log is not None:  # the whole output of a red run, to read its failures
        log.parent.mkdir(parents=True, exist_ok=True)  # a --logs folder not made yet lost a red run's output
        log.write_text(p.stdout + p.stderr)
        bad.append(f"(output in {log})")
    summary = (last[-1] if last else p.stdout[-300:]).strip()
    return p.returncode, time.monotonic() - t0, "\n    ".join([summary, *bad])


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else ["-q"]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="runs in a row (default: 5)")
    ap.add_argument("--mode", choices=("busy", "background", "quiet"), default="busy",
                    help="busy: one core kept busy by a busy loop; background: started from a background "
                         "shell; quiet: neither (default: busy)")
    ap.add_argument("--logs", type=Path, default=Path("."), help="where a failed run's output goes (default: .)")
    args = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    hog = subprocess.Popen([sys.executable, "-c", BUSY]) if args.mode == "busy" else None
    failed = 0
    try:
        for k in range(args.runs):
            rc, seconds, line = run_once(extra, args.mode, args.logs / f"suite-stress-{args.mode}-{k + 1}.log")
            failed += rc != 0
            print(f"run {k + 1}/{args.runs} ({args.mode}): exit {rc} in {seconds:.0f} s: {line}", flush=True)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    print(f"suite_stress: {args.runs - failed} of {args.runs} runs passed ({args.mode})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
