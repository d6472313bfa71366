"""heapscan measure against Open3D's watertight check and volume. Called by mesh_checks.sh."""
import json
import subprocess
import sys
import time
from pathlib import Path

import open3d as o3d

hs, work, data = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
files = []
for res in (100, 500):  # about 40k and 1M faces
    path = work / f"sphere_res{res}.ply"
    o3d.io.write_triangle_mesh(str(path), o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res))
    files.append(path)
if data:
    files += sorted(p for p in (Path(data) / "meshes_known_volume").rglob("*") if p.suffix.lower() in {".ply", ".obj", ".stl", ".off"})


def ours(path):
    t = time.perf_counter()
    out = subprocess.run([hs, "--json", "measure", "--mesh", str(path)], check=True, capture_output=True, text=True).stdout
    r = json.loads(out)[0]["report"]
    return time.perf_counter() - t, r["topology"]["watertight"], r["volume_m3"], r["topology"]["faces"]


# Open3D's is_watertight includes an O(F^2) self-intersection test: it runs in a child process with a limit.
OPEN3D_LIMIT_S = 120
CHILD = """
import sys, time, open3d as o3d
t = time.perf_counter()
m = o3d.io.read_triangle_mesh(sys.argv[1])
tight = m.is_watertight()
try:
    vol = m.get_volume()
except RuntimeError:
    vol = None
print(time.perf_counter() - t, tight, vol)
"""


def theirs(path):
    try:
        out = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, timeout=OPEN3D_LIMIT_S, check=True).stdout.split()
    except subprocess.TimeoutExpired:
        return None, None, None
    return float(out[0]), out[1] == "True", None if out[2] == "None" else float(out[2])


print(f"open3d {o3d.__version__}; wall time per file (heapscan: whole process incl. reading)")
print(f"{'mesh':<34} {'faces':>8} {'ours s':>7} {'o3d s':>7} {'ratio':>6} {'tight ours/o3d':>15} {'volume ours':>14} {'volume o3d':>14}")
for f in files:
    a_t, a_tight, a_vol, faces = ours(f)
    b_t, b_tight, b_vol = theirs(f)
    av = f"{a_vol:.9g}" if a_vol is not None else "open"
    if b_t is None:
        print(f"{f.name[:34]:<34} {faces:>8} {a_t:>7.3f} {'>' + str(OPEN3D_LIMIT_S):>7} {'<' + format(a_t / OPEN3D_LIMIT_S, '.3f'):>6} {str(a_tight) + '/?':>15} {av:>14} {'timeout':>14}", flush=True)
        continue
    bv = f"{b_vol:.9g}" if b_vol is not None else "refused"
    print(f"{f.name[:34]:<34} {faces:>8} {a_t:>7.3f} {b_t:>7.3f} {a_t / b_t:>6.2f} {str(a_tight) + '/' + str(b_tight):>15} {av:>14} {bv:>14}", flush=True)
