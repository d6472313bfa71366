"""Times heapscan convert against Open3D on the same cloud files. Called by cloud_io.sh."""
import statistics
import subprocess
import sys
import time
from pathlib import Path

import open3d as o3d

heapscan, work = sys.argv[1], Path(sys.argv[2])
src = work / "shapes" / "sphere_cloud.ply"
RUNS = 5


def median_seconds(fn):
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def ours(a, b):
    subprocess.run([heapscan, "convert", str(a), str(b)], check=True, stdout=subprocess.DEVNULL)


def theirs(a, b):
    pc = o3d.io.read_point_cloud(str(a))
    o3d.io.write_point_cloud(str(b), pc, write_ascii=False, compressed=False)


n = len(o3d.io.read_point_cloud(str(src)).points)
print(f"{n} points with normals and colours; median of {RUNS} runs; open3d {o3d.__version__}")
print(f"{'step':<24} {'heapscan s':>11} {'open3d s':>10} {'ratio':>7}")
for name, a, b in [("PLY -> PCD (binary)", src, "x.pcd"), ("PCD -> PLY (binary)", "x.pcd", "y.ply")]:
    a = work / a if not isinstance(a, Path) else a
    t_ours = median_seconds(lambda: ours(a, work / ("ours_" + b)))
    t_theirs = median_seconds(lambda: theirs(a, work / b))
    print(f"{name:<24} {t_ours:>11.3f} {t_theirs:>10.3f} {t_ours / t_theirs:>7.2f}")
