"""Wall time and peak memory of the test suite, run as the README says (``.ci/run``).

Runs, in a subprocess from the repository root, the README's test command

    python3 -m venv .venv && .venv/bin/pip install -q -e ".[test]"    (the "install" step, timed apart)
    .venv/bin/python -m pytest -q                                      (the suite)

and, while the suite runs, polls ``/proc`` (Linux) every ``--interval`` s for the suite's process
tree: each process's peak resident set size (``VmHWM``, exact between polls), the sum of the
current resident sets of all of them, and the sum of their proportional set sizes (``Pss``: each
shared page split among the processes mapping it).  The pytest-xdist workers, the monitor's
subprocesses and the Dask workers run side by side, so the summed PSS is what the machine must
hold; the summed RSS overstates it by counting the shared libraries once per process.  The kernel's ``ru_maxrss`` of the waited process tree (the largest
single process) cross-checks the polled peak.  Also reports the CPU time of the tree and how many
cores *other* processes used meanwhile (a shared machine makes the wall time pessimistic).

Budget (issue 11): peak memory <= 2 GiB (the largest process, and the summed PSS of all of them at
once), wall time <= 5 min on 2 cores.
Not a test: the suite takes minutes.

    .venv/bin/python benchmarks/bench_testsuite.py [--skip-install] [-- PYTEST_ARGS...]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (BENCH_DIR, REPO_DIR, OtherCpuLoad, format_table, load_average, metadata,  # noqa: E402
                     write_json)

INSTALL = 'python3 -m venv .venv && .venv/bin/pip install -q -e ".[test]"'
PYTEST = [".venv/bin/python", "-m", "pytest", "-q"]
BUDGET_RSS_MIB = 2048.0
BUDGET_WALL_S = 300.0


def _proc_table() -> dict[int, tuple[int, str]]:
    """``pid -> (parent pid, command name)`` of every process (``/proc/PID/stat``)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:  # the process ended meanwhile
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        out[int(entry)] = (int(stat[stat.rindex(")") + 2:].split()[1]), name)
    return out


def _memory_mib(pid: int) -> tuple[float, float, float | None] | None:
    """``(VmRSS, VmHWM, Pss)`` of a process in MiB, or None once it has ended.

    ``Pss`` (``/proc/PID/smaps_rollup``, Linux >= 4.14; None where it cannot be read) divides each
    shared page among the processes that map it: summed over processes it counts the shared
    libraries (NumPy, OpenCV, FFmpeg, ... mapped by every worker) once, where the summed RSS counts
    them once per process.
    """
    rss = hwm = pss = None
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / 1024.0
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1]) / 1024.0
    except OSError:
        return None
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    pss = int(line.split()[1]) / 1024.0
                    break
    except OSError:
        pass
    return None if rss is None or hwm is None else (rss, hwm, pss)


class TreeMonitor(threading.Thread):
    """Polls the process tree under ``root``: per-process peak RSS and the peak of the summed RSS."""

    def __init__(self, root: int, interval_s: float):
        super().__init__(daemon=True)
        self.root, self.interval_s = root, interval_s
        self.peak_by_pid: dict[int, tuple[str, float]] = {}
        self.sum_peak_mib = 0.0
        self.pss_sum_peak_mib: float | None = 0.0  # None once a process's Pss could not be read
        self.most_processes = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            table = _proc_table()
            tree, frontier = set(), [self.root]
            while frontier:
                pid = frontier.pop()
                tree.add(pid)
                frontier += [p for p, (ppid, _) in table.items() if ppid == pid and p not in tree]
            total, pss_total, alive = 0.0, 0.0, 0
            for pid in tree:
                mem = _memory_mib(pid)
                if mem is None:
                    continue
                rss, hwm, pss = mem
                total += rss
                pss_total = None if pss is None or pss_total is None else pss_total + pss
                alive += 1
                name = table.get(pid, (0, "?"))[1]
                self.peak_by_pid[pid] = (name, max(hwm, self.peak_by_pid.get(pid, (name, 0.0))[1]))
            self.sum_peak_mib = max(self.sum_peak_mib, total)
            if self.pss_sum_peak_mib is not None:
                self.pss_sum_peak_mib = None if pss_total is None else max(self.pss_sum_peak_mib, pss_total)
            self.most_processes = max(self.most_processes, alive)
            self.stop.wait(self.interval_s)


def run_install() -> float:
    t0 = time.perf_counter()
    subprocess.run(INSTALL, shell=True, cwd=REPO_DIR, check=True)
    return time.perf_counter() - t0


def run_suite(pytest_args: list[str], interval_s: float) -> dict:
    other = OtherCpuLoad()
    load_start = load_average()
    t0 = time.perf_counter()
    proc = subprocess.Popen(PYTEST + pytest_args, cwd=REPO_DIR, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    monitor = TreeMonitor(proc.pid, interval_s)
    monitor.start()
    output = proc.stdout.read()  # the pipe must be drained while the suite runs
    _, status, usage = os.wait4(proc.pid, 0)
    wall_s = time.perf_counter() - t0
    monitor.stop.set()
    monitor.join()
    proc.returncode = os.waitstatus_to_exitcode(status)
    summary = next((line.strip("= ") for line in reversed(output.splitlines())
                    if re.search(r"\d+ (passed|failed|error)", line)), "")
    peaks = sorted(((hwm, name, pid) for pid, (name, hwm) in monitor.peak_by_pid.items()), reverse=True)
    return {"command": " ".join(PYTEST + pytest_args), "exit_code": proc.returncode, "summary": summary,
            "wall_s": wall_s, "cpu_s": usage.ru_utime + usage.ru_stime,
            # Linux: ru_maxrss of the waited child is the largest of its tree's processes, in KiB
            "ru_maxrss_mib": usage.ru_maxrss / 1024.0 if sys.platform.startswith("linux") else None,
            "peak_rss_largest_mib": peaks[0][0] if peaks else None,
            "peak_rss_sum_mib": monitor.sum_peak_mib, "peak_pss_sum_mib": monitor.pss_sum_peak_mib,
            "processes_at_once": monitor.most_processes,
            "process_peaks_mib": [{"pid": pid, "name": name, "peak_rss_mib": hwm} for hwm, name, pid in peaks],
            "other_processes_cpu_cores": other.cores(), "load_average": {"start": load_start,
                                                                          "end": load_average()},
            "output_tail": output.splitlines()[-60:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-install", action="store_true", help="run only the pytest step (.venv exists)")
    ap.add_argument("--interval", type=float, default=0.2, help="polling interval of /proc, s")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_testsuite.json", help="output JSON")
    ap.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = ap.parse_args()
    if not os.path.isdir("/proc/self"):
        sys.exit("bench_testsuite needs Linux /proc to follow the suite's processes")
    install_s = None if args.skip_install else run_install()
    print("running the test suite ...", file=sys.stderr)
    r = run_suite(args.pytest_args, args.interval)
    r["install_s"] = install_s
    mib = lambda v: "-" if v is None else f"{v:.0f}"  # noqa: E731
    rows = [["install (venv + pip)", "-" if install_s is None else f"{install_s:.0f}", "", ""],
            ["pytest wall time", f"{r['wall_s']:.0f}", f"{BUDGET_WALL_S:.0f}",
             "ok" if r["wall_s"] <= BUDGET_WALL_S else "OVER"],
            ["pytest CPU time (all processes)", f"{r['cpu_s']:.0f}", "", ""],
            ["peak RSS, largest process (MiB)", mib(r["peak_rss_largest_mib"]), f"{BUDGET_RSS_MIB:.0f}",
             "ok" if (r["peak_rss_largest_mib"] or 0) <= BUDGET_RSS_MIB else "OVER"],
            ["  kernel ru_maxrss of the tree (MiB)", mib(r["ru_maxrss_mib"]), "", ""],
            ["peak RSS, sum over processes (MiB)", mib(r["peak_rss_sum_mib"]), "", ""],
            ["peak PSS, sum over processes (MiB)", mib(r["peak_pss_sum_mib"]), f"{BUDGET_RSS_MIB:.0f}",
             "-" if r["peak_pss_sum_mib"] is None else "ok" if r["peak_pss_sum_mib"] <= BUDGET_RSS_MIB else "OVER"],
            ["processes at once", r["processes_at_once"], "", ""],
            ["other processes' CPU (cores)", "-" if r["other_processes_cpu_cores"] is None
             else f"{r['other_processes_cpu_cores']:.2f}", "", ""]]
    print(f"test suite: {r['command']}  ->  {r['summary']} (exit {r['exit_code']})")
    print(format_table(["", "value", "budget", ""], rows, align="lrrl"))
    print("\nlargest processes (peak RSS MiB): " + ", ".join(
        f"{p['name']}[{p['pid']}] {p['peak_rss_mib']:.0f}" for p in r["process_peaks_mib"][:4]))
    write_json(args.json, {**metadata("bench_testsuite", vars(args)), "results": r})
    print(f"\nwrote {args.json}")
    sys.exit(r["exit_code"])


if __name__ == "__main__":
    main()
