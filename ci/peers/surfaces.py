"""heapscan mesh (Poisson, ball pivoting) against Open3D and pymeshlab on the same clouds. Called by surfaces.sh."""
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

try:
    import pymeshlab
except ImportError:
    pymeshlab = None

hs, work = sys.argv[1], Path(sys.argv[2])
RUNS = 3
DEPTHS = (8, 9)  # Poisson at both, as the issue asks
MESHLAB_BPA_MAX_POINTS = 50_000  # pymeshlab's ball pivoting took 95 s a run on 100k points (2026-12-14)
RADIUS_FACTORS = (3.0, 6.0)  # times the mean nearest-neighbour spacing, as heapscan's default


def run_json(args):
    return json.loads(subprocess.run([hs, "--json", *args], check=True, capture_output=True, text=True).stdout)


def judge(mesh_path, truth_path, analytic):
    r = run_json(["measure", "--mesh", str(mesh_path), "--reference", str(truth_path), "--samples", "20000"])[0]
    vol = r["report"]["volume_m3"]
    err = None if vol is None else 100.0 * (vol / analytic - 1.0)
    return r["report"]["topology"]["faces"], r["report"]["topology"]["watertight"], err, r["distance"]["chamfer"]


def ours(cloud, out, method, radii, depth):
    times = []
    for _ in range(RUNS):
        args = ["mesh", "--cloud", str(cloud), "--method", method, "--out", str(out)]
        if method == "poisson":
            args += ["--depth", str(depth)]
        else:
            args += ["--radii", ",".join(f"{r:.9g}" for r in radii)]
        times.append(run_json(args)["seconds"])
    return statistics.median(times)


def open3d_run(cloud, out, method, radii, depth):
    pcd = o3d.io.read_point_cloud(str(cloud))
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        if method == "poisson":
            mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
        else:
            mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pcd, o3d.utility.DoubleVector(radii))
        times.append(time.perf_counter() - t)
    o3d.io.write_triangle_mesh(str(out), mesh)
    return statistics.median(times)


def meshlab_run(cloud, out, method, radii, depth):
    times = []
    for _ in range(RUNS):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(cloud))
        t = time.perf_counter()
        if method == "poisson":
            ms.generate_surface_reconstruction_screened_poisson(depth=depth)
        else:
            # pymeshlab takes one radius per call (absolute, via PercentageValue of the bbox diagonal otherwise).
            for r in radii:
                ms.generate_surface_reconstruction_ball_pivoting(ballradius=pymeshlab.PureValue(r))
        times.append(time.perf_counter() - t)
    ms.save_current_mesh(str(out))
    return statistics.median(times)


tools = [("open3d " + o3d.__version__, open3d_run)]
if pymeshlab is not None:
    tools.append(("pymeshlab", meshlab_run))
print(f"median of {RUNS} runs of the reconstruction call (no file I/O); volume and Chamfer by heapscan measure")
print(f"{'cloud':<20} {'method':<8} {'tool':<14} {'s':>7} {'ours/it':>7} {'faces':>8} {'tight':>6} {'vol err %':>10} {'chamfer':>9}")
for folder in sorted(p for p in work.glob("shapes_*") if p.is_dir()):
    truth = json.loads((folder / "shapes.json").read_text())
    for shape in truth["shapes"]:
        name, analytic = shape["name"], shape["volume_m3"]
        cloud, truth_mesh = folder / f"{name}_cloud.ply", folder / f"{name}.ply"
        pcd = o3d.io.read_point_cloud(str(cloud))
        spacing = float(np.mean(pcd.compute_nearest_neighbor_distance()))
        radii = [f * spacing for f in RADIUS_FACTORS]
        label = f"{name} {folder.name[len('shapes_'):]}"
        for method, depth in [("poisson", d) for d in DEPTHS] + [("bpa", None)]:
            tag = method if depth is None else f"{method}{depth}"
            mine = work / f"{folder.name}_{name}_{tag}_ours.ply"
            t_ours = ours(cloud, mine, method, radii, depth)
            f, w, e, c = judge(mine, truth_mesh, analytic)
            es = "open" if e is None else f"{e:.3f}"
            print(f"{label:<20} {tag:<8} {'heapscan':<14} {t_ours:>7.3f} {'':>7} {f:>8} {str(w):>6} {es:>10} {c:>9.5f}", flush=True)
            for tool, fn in tools:
                if tool == "pymeshlab" and method == "bpa" and len(pcd.points) > MESHLAB_BPA_MAX_POINTS:
                    print(f"{label:<20} {tag:<8} {tool:<14} skipped: about 95 s a run on 100k points")
                    continue
                theirs = work / f"{folder.name}_{name}_{tag}_{tool.split()[0]}.ply"
                try:
                    t = fn(cloud, theirs, method, radii, depth)
                except Exception as exc:  # a peer's failure is reported, not fatal
                    print(f"{label:<20} {tag:<8} {tool:<14} failed: {exc}")
                    continue
                f, w, e, c = judge(theirs, truth_mesh, analytic)
                es = "open" if e is None else f"{e:.3f}"
                print(f"{label:<20} {tag:<8} {tool:<14} {t:>7.3f} {t_ours / t:>7.2f} {f:>8} {str(w):>6} {es:>10} {c:>9.5f}", flush=True)
