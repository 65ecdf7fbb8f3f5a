"""A newcomer's first ``uwbswarm solve``: a fresh venv, ``pip install`` of the project, then two solves.

Run: ``python benchmarks/bench_first_use.py [--keep] [--venv DIR] [--pip-args ...]``. Prints only; needs pip's
index (or its cache). Steps, each timed:

1. ``python -m venv`` in a new folder under /tmp and ``pip install`` of this checkout (not editable, so the
   compiled loops are cached inside the new venv, as after a user's install);
2. the first ``uwbswarm solve`` on a small table (200 epochs, 8 anchors, one NLOS range per epoch), which
   compiles the solver loops, and the second one, which loads them from numba's cache;
3. for ``solve``, ``live`` (replaying a capture) and ``demo``: the time from the process's start to the first
   input file it opens (``open`` audit events: the anchors table for ``solve`` and ``live``; ``demo`` reads
   nothing, so its figure is the time to the start of the demo's work, its first import of
   ``uwbswarm.analysis.demo``).

Targets (issue 17): first solve <= 10 s, later calls ready within 0.5 s.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ANCHORS = np.concatenate([np.array([[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0]], float)] * 2) + np.repeat(
    [[0, 0, 0], [0, 0, 7.9]], 4, axis=0
)

#: Run inside the new venv: time from this process's start (``/proc/self/stat``) to the first ``open`` of a
#: path containing MARK, or to the first import of the module MARK names; the process then ends there.
PROBE = r"""
import os, sys
def _age():
    with open("/proc/self/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    with open("/proc/uptime") as f:
        wall = float(f.read().split()[0]) - int(fields[19]) / tick
    return wall, (int(fields[11]) + int(fields[12])) / tick
mark, seen = sys.argv[1], []
def hook(event, args):
    hit = (event == "open" and isinstance(args[0], str) and mark in args[0]) or (
        event == "import" and args[0] == mark)
    if hit and not seen:
        seen.append(1)
        print("READY %.3f %.3f" % _age(), file=sys.stderr, flush=True)
        os._exit(0)
sys.addaudithook(hook)
from uwbswarm.cli.main import main
sys.argv = ["uwbswarm", *sys.argv[2:]]
raise SystemExit(main())
"""


def write_tables(folder: Path, n: int = 200, seed: int = 3) -> tuple[Path, Path]:
    """anchors.csv and ranges.csv (epoch, tag_id, anchor_id, range_m) of a small simulated flight."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, [18.0, 12.0, 7.9], (n, 3))
    r = np.linalg.norm(pts[:, None] - ANCHORS, axis=2) + rng.normal(0, 0.1, (n, len(ANCHORS)))
    r[np.arange(n), rng.integers(0, len(ANCHORS), n)] += rng.uniform(0.3, 1.5, n)
    anchors, ranges = folder / "anchors.csv", folder / "ranges.csv"
    anchors.write_text(
        "anchor_id,x,y,z\n" + "".join(f"{i},{a[0]},{a[1]},{a[2]}\n" for i, a in enumerate(ANCHORS))
    )
    rows = (f"{e},1,{i},{r[e, i]:.4f}\n" for e in range(n) for i in range(len(ANCHORS)))
    ranges.write_text("epoch,tag_id,anchor_id,range_m\n" + "".join(rows))
    return anchors, ranges


def run(cmd: list[str], env: dict[str, str] | None = None, timeout: float = 1800) -> tuple[float, float, str]:
    """Run a command; return its wall and CPU (user + system) times (s) and its stderr. Raises on a non-zero
    exit."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... exited {out.returncode}: {out.stderr[-2000:]}")
    return wall, cpu, out.stderr


def ready_time(python: Path, mark: str, argv: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU seconds from the start of ``uwbswarm ARGV`` to its first open of MARK (see
    :data:`PROBE`); the CPU time is what a loaded machine stretches the wall time from."""
    _, _, err = run([str(python), "-c", PROBE, mark, *argv], env=env)
    lines = [line.split() for line in err.splitlines() if line.startswith("READY ")]
    return (float(lines[0][1]), float(lines[0][2])) if lines else (float("nan"), float("nan"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--venv", default=None, help="folder of the new venv (default: a new one in /tmp)")
    parser.add_argument("--keep", action="store_true", help="keep the venv afterwards")
    parser.add_argument("--pip-args", nargs=argparse.REMAINDER, default=[], help="extra pip install args")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="uwbswarm-first-use-"))
    venv = Path(args.venv) if args.venv else work / "venv"
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; venv {venv}")
    try:
        wall, _, _ = run([sys.executable, "-m", "venv", str(venv)])
        python, tool = venv / "bin" / "python", venv / "bin" / "uwbswarm"
        print(f"   venv created                       {wall:7.1f} s")
        wall, _, _ = run([str(python), "-m", "pip", "install", "-q", str(ROOT), *args.pip_args])
        print(f"   pip install {ROOT.name:22s} {wall:7.1f} s")
        anchors, ranges = write_tables(work)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "NUMBA_", "VIRTUAL_ENV"))}
        solve = ["solve", "--anchors", str(anchors), "--ranges", str(ranges), "-o", str(work / "out.csv")]
        for label in ("first", "second"):
            wall, cpu, err = run([str(tool), *solve], env=env)
            note = "; printed the compiling line" if "compiling" in err else ""
            target = 10.0 if label == "first" else None
            verdict = (
                f"  (target <= {target:.0f} s: {'met' if wall <= target else 'NOT met'})" if target else ""
            )
            print(f"   {label} uwbswarm solve (200 epochs)    {wall:7.2f} s (CPU {cpu:.2f} s{note}){verdict}")
        capture = work / "capture.bin"
        capture.write_bytes(b"")
        probes = {
            "solve": (anchors.name, solve),
            "live": (
                anchors.name,
                ["live", f"replay:{capture}", "--anchors", str(anchors), "--duration", "0.1"],
            ),
            "demo": ("uwbswarm.analysis.demo", ["-q", "demo", "--quick", "-o", str(work / "report")]),
        }
        print("   start-up, from the process's start to its first input (target <= 0.5 s):")
        for name, (mark, cmd) in probes.items():
            try:
                times = [ready_time(python, mark, cmd, env) for _ in range(3)]
            except (RuntimeError, subprocess.TimeoutExpired) as err:
                print(f"      {name:6s} failed: {str(err).splitlines()[0][:150]}")
                continue
            best = min(t[0] for t in times)
            print(
                f"      {name:6s} {best:6.3f} s wall (best of 3: {', '.join(f'{t[0]:.3f}' for t in times)}; "
                f"CPU {', '.join(f'{t[1]:.2f}' for t in times)} s)  {'met' if best <= 0.5 else 'NOT met'}"
            )
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
            if args.venv:
                shutil.rmtree(venv, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
