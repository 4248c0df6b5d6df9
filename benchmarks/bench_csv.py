"""Reading a long IMU CSV: ``optivib imu`` against ``np.loadtxt`` on the same file; ``gma_rotation`` old vs new.

Writes a 20-minute, 500 Hz IMU record (600 000 rows; columns ``t_s, ax, ay, az`` in m/s^2 and
``gx, gy, gz`` in deg/s, as a logger writes them: 3 decimals for the time, 6 for the accelerations,
5 for the rates) into ``benchmarks/.cache/imu_<hash>.csv`` (the hash covers the row count and the
seed), then times, interleaved, ``--repeats`` times each (medians):

* ``np.loadtxt`` - ``np.loadtxt(path, delimiter=",", skiprows=1)``, every column: the floor;
* ``pyarrow.csv`` - ``pyarrow.csv.read_csv(path)`` and every column to NumPy (if pyarrow is installed);
* ``stdlib csv (old reader)`` - what ``read_sensor_table`` did before the fast path:
  ``read_csv_rows`` (the :mod:`csv` module, a list per row), the rows transposed and the two columns
  ``optivib imu`` needs (``t_s``, ``az``) converted with ``np.array(..., float)``;
* ``read_sensor_table`` - the call ``optivib imu --axis az`` makes (fast path: only ``t_s`` and
  ``az`` are converted, by ``np.loadtxt`` with ``usecols``), checks and unit conversion included;
* ``optivib imu (subprocess)`` - ``optivib -q imu IMU.csv --axis az --band 0.5 40 -o vib.csv``, wall
  time: interpreter start-up, imports (SciPy's signal module alone takes about 1 s), reading,
  static detection, band-pass and integration, writing 600 000 rows of ``vib.csv`` and ``vib.json``;
* ``python -c np.loadtxt (subprocess)`` - the floor as a command: start-up, NumPy import, loadtxt.

Ratios are to ``np.loadtxt`` in this process (goal of issue 11: ``optivib imu`` within 1.5x).
Then ``gma_rotation`` on ``--gma-samples`` (20 000) quaternions of a random walk with 5 % dropouts:
the previous implementation (a SciPy ``Rotation`` per sample, kept here as ``gma_rotation_objects``)
against the current one, with the largest difference of the outputs.

Run::

    /tmp/venv/bin/python benchmarks/bench_csv.py              # ~1.5 min the first time, then ~1 min
    /tmp/venv/bin/python benchmarks/bench_csv.py --repeats 5 --no-cli
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (BENCH_DIR, CACHE_DIR, OtherCpuLoad, format_table, load_average, metadata,  # noqa: E402
                     param_hash, write_json)
from bench_throughput import optivib_command  # noqa: E402

FS_HZ = 500.0
COLUMNS = ("t_s", "ax", "ay", "az", "gx", "gy", "gz")


def imu_csv(n_rows: int, seed: int) -> Path:
    """The cached IMU record (written once per row count and seed)."""
    path = CACHE_DIR / f"imu_{param_hash({'rows': n_rows, 'seed': seed, 'fs_hz': FS_HZ, 'v': 1})}.csv"
    if path.exists():
        return path
    CACHE_DIR.mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    t = np.arange(n_rows) / FS_HZ
    w = 2 * np.pi * np.array([1.7, 4.3, 11.9])
    amp_m = np.array([2.0e-3, 0.8e-3, 0.2e-3])
    az = 9.80665 - (amp_m * w**2 * np.sin(np.outer(t, w))).sum(axis=1)
    acc = np.column_stack([0.02 * np.sin(0.1 * t), -0.01 * np.cos(0.07 * t), az]) + rng.normal(0, 0.02, (n_rows, 3))
    gyro = rng.normal(0, 0.05, (n_rows, 3))
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        np.savetxt(f, np.column_stack([t, acc, gyro]), fmt=["%.3f"] + ["%.6f"] * 3 + ["%.5f"] * 3, delimiter=",")
    tmp.replace(path)
    return path


def read_loadtxt(path: Path):
    return np.loadtxt(path, delimiter=",", skiprows=1)


def read_pyarrow(path: Path):
    import pyarrow.csv as pc

    table = pc.read_csv(path)
    return [table.column(c).to_numpy() for c in table.column_names]


def read_stdlib(path: Path):
    """The sensor-table CSV path before the fast path: rows by the csv module, transposed, two columns to float."""
    from optivib.io._csvfile import read_csv_rows

    header, numbered = read_csv_rows(path)
    cols = list(zip(*(r for _, r in numbered)))
    return [np.array(cols[header.index(c)], dtype=np.float64) for c in ("t_s", "az")]


def read_table(path: Path):
    from optivib.sensors import read_sensor_table

    return read_sensor_table(path, channels=["az"], units={"az": "m/s2"}, kind="generic")


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    return elapsed


def gma_rotation_objects(q: np.ndarray, alpha: float, valid: np.ndarray) -> np.ndarray:
    """The previous ``gma_rotation``: one SciPy ``Rotation`` per sample (for the timing and the difference)."""
    from scipy.spatial.transform import Rotation

    iv = np.flatnonzero(valid)
    Rin = Rotation.from_quat(q[iv])
    qs = np.empty((iv.size, 4))
    S = Rin[0]
    qs[0] = S.as_quat()
    for j in range(1, iv.size):
        S = S * Rotation.from_rotvec(alpha * (S.inv() * Rin[j]).as_rotvec())
        qj = S.as_quat()
        qs[j] = -qj if np.dot(qj, qs[j - 1]) < 0 else qj
    hold = np.maximum.accumulate(np.where(valid, np.cumsum(valid) - 1, -1))
    out = np.full(q.shape, np.nan)
    out[hold >= 0] = qs[hold[hold >= 0]]
    return out


def bench_gma(n: int, seed: int) -> dict:
    from scipy.spatial.transform import Rotation

    from optivib.pose import GMA_ALPHA, gma_rotation

    rng = np.random.default_rng(seed)
    q = (Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0))).as_quat()
    valid = rng.random(n) > 0.05
    t0 = time.perf_counter()
    old = gma_rotation_objects(q, GMA_ALPHA, valid)
    t1 = time.perf_counter()
    new = gma_rotation(q, GMA_ALPHA, valid=valid)
    t2 = time.perf_counter()
    return {"samples": n, "old_s": t1 - t0, "new_s": t2 - t1, "max_abs_difference": float(np.nanmax(np.abs(old - new)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=600_000, help="rows of the IMU CSV (600 000 = 20 min at 500 Hz)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each reader (median)")
    ap.add_argument("--gma-samples", type=int, default=20_000, help="samples for gma_rotation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cli", action="store_true", help="skip the subprocess runs")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_csv.json")
    args = ap.parse_args(argv)

    path = imu_csv(args.rows, args.seed)
    print(f"{path.name}: {args.rows} rows, {path.stat().st_size / 1e6:.1f} MB", file=sys.stderr)
    modes = {"np.loadtxt": lambda: read_loadtxt(path)}
    try:
        import pyarrow  # noqa: F401

        modes["pyarrow.csv"] = lambda: read_pyarrow(path)
    except ImportError:
        pass
    modes["stdlib csv (old reader)"] = lambda: read_stdlib(path)
    modes["read_sensor_table"] = lambda: read_table(path)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_cli:
            vib = str(Path(tmp) / "vib.csv")
            imu_cmd = optivib_command() + ["-q", "imu", str(path), "--axis", "az", "--band", "0.5", "40", "-o", vib]
            floor_cmd = [sys.executable, "-c", "import sys, numpy as np; "
                         "np.loadtxt(sys.argv[1], delimiter=',', skiprows=1)", str(path)]
            modes["optivib imu (subprocess)"] = lambda: run(imu_cmd)
            modes["python -c np.loadtxt (subprocess)"] = lambda: run(floor_cmd)
        read_table(path)  # imports and first-touch of the file out of the timings
        times: dict[str, list[float]] = {m: [] for m in modes}
        other = OtherCpuLoad()
        for k in range(args.repeats):
            for m, fn in modes.items():
                print(f"  run {k + 1}/{args.repeats}: {m}", file=sys.stderr)
                t0 = time.perf_counter()
                got = fn()
                elapsed = time.perf_counter() - t0
                times[m].append(got if isinstance(got, float) else elapsed)
        other_cores = other.cores()
    med = {m: float(np.median(v)) for m, v in times.items()}
    floor = med["np.loadtxt"]
    rows = [[m, f"{med[m]:.2f}", f"{med[m] / floor:.2f}", " ".join(f"{v:.2f}" for v in times[m])] for m in modes]
    print(f"\nreading {args.rows} rows x {len(COLUMNS)} columns ({path.stat().st_size / 1e6:.1f} MB), "
          f"median of {args.repeats}")
    print(format_table(["mode", "wall s", "x np.loadtxt", "runs s"], rows))
    if other_cores is not None:
        print(f"other processes used {other_cores:.2f} CPUs during the timed runs (load {load_average()})")

    gma = bench_gma(args.gma_samples, args.seed)
    print(f"\ngma_rotation on {gma['samples']} samples (5 % dropouts)")
    print(format_table(["implementation", "wall s", "speed-up"],
                       [["Rotation per sample (previous)", f"{gma['old_s']:.2f}", "1.0"],
                        ["unit quaternions (current)", f"{gma['new_s']:.3f}", f"{gma['old_s'] / gma['new_s']:.0f}"]]))
    print(f"largest difference of the outputs: {gma['max_abs_difference']:.1e}")

    out = metadata("bench_csv", {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()})
    out.update(file={"name": path.name, "rows": args.rows, "columns": list(COLUMNS), "bytes": path.stat().st_size},
               timings_s=times, median_s=med, ratio_to_loadtxt={m: med[m] / floor for m in med},
               other_cpu_cores=other_cores, load_average=load_average(), gma_rotation=gma)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
