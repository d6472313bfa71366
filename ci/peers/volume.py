"""Side by side on the same heap photos: `heapscan volume` (marker scale, its defaults) against a peer pipeline of
pycolmap (sparse SfM on the CPU, its defaults; COLMAP's dense stereo needs CUDA) + Open3D (normals, screened
Poisson depth 8, density trimming, RANSAC ground plane) + the volume above that plane. The peer has no marker
detector, so it is given the true scale: its camera centres are aligned to the true ones (an oracle it would not
have in the field). Prints true and estimated volumes, errors, wall times and our time over the peer's.

    python ci/peers/volume.py HEAPSCAN_BIN WORK_DIR SEED...
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from sfm import read_images, run_pycolmap, umeyama  # noqa: E402


def volume_above(vertices, triangles, normal, offset):
    """Volume between a mesh and a plane n.p = d, counting what lies above: triangles wholly above at once,
    those crossing the plane clipped one by one (as `heapscan measure --ground` computes it)."""
    n = normal / np.linalg.norm(normal)
    e1 = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = e1 - n * (n @ e1)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    h = vertices @ n - offset
    uv = np.stack([vertices @ e1, vertices @ e2], 1)

    def prism(a, b, c, ha, hb, hc):
        ab, ac = b - a, c - a
        return 0.5 * (ab[..., 0] * ac[..., 1] - ac[..., 0] * ab[..., 1]) * (ha + hb + hc) / 3.0

    th = h[triangles]
    above = (th >= 0).all(1)
    t = triangles[above]
    total = prism(uv[t[:, 0]], uv[t[:, 1]], uv[t[:, 2]], h[t[:, 0]], h[t[:, 1]], h[t[:, 2]]).sum()
    for tri in triangles[(th >= 0).any(1) & ~above]:
        poly = []
        for k in range(3):
            p, q = tri[k], tri[(k + 1) % 3]
            if h[p] >= 0:
                poly.append((uv[p], h[p]))
            if (h[p] >= 0) != (h[q] >= 0):
                s = h[p] / (h[p] - h[q])
                poly.append((uv[p] + (uv[q] - uv[p]) * s, 0.0))
        for j in range(1, len(poly) - 1):
            total += prism(poly[0][0], poly[j][0], poly[j + 1][0], poly[0][1], poly[j][1], poly[j + 1][1])
    return total


def read_points(path):
    """XYZ of a COLMAP points3D.txt."""
    rows = [l.split() for l in open(path) if l.strip() and not l.startswith("#")]
    return np.array([[float(v) for v in r[1:4]] for r in rows]).reshape(-1, 3)


def peer(images, truth_dir, work):
    import open3d as o3d
    t = time.time()
    path, _ = run_pycolmap(images, work)
    if path is None:
        return None, time.time() - t, "no model"
    txt = os.path.dirname(path)
    est, truth = read_images(path), read_images(os.path.join(truth_dir, "images.txt"))
    names = sorted(set(est) & set(truth))
    if len(names) < 3:
        return None, time.time() - t, f"{len(names)} photos registered"
    centre = lambda rt: -rt[0].T @ rt[1]
    s, r, tr = umeyama(np.array([centre(est[n]) for n in names]), np.array([centre(truth[n]) for n in names]))
    pts = read_points(os.path.join(txt, "points3D.txt"))
    pts = (s * (r @ pts.T)).T + tr
    cams = np.array([centre(truth[n]) for n in names])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    pcd.orient_normals_towards_camera_location(cams.mean(0))
    plane, _ = pcd.segment_plane(0.02, 3, 1000)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=8)
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.1))
    n, d = np.array(plane[:3]), -plane[3]
    if n @ cams.mean(0) - d < 0:
        n, d = -n, -d
    v = volume_above(np.asarray(mesh.vertices), np.asarray(mesh.triangles), n, d)
    return v, time.time() - t, f"{len(names)}/8 registered, {len(pts)} points"


def ours(hs, images, truth, work):
    t = time.time()
    p = subprocess.run([hs, "--json", "volume", "--images", images, "--out", work, "--marker-size", "0.25",
                        "--truth", truth], capture_output=True, text=True)
    dt = time.time() - t
    if p.returncode != 0:
        return None, dt, p.stderr.strip().splitlines()[-1]
    r = json.loads(p.stdout)
    return r["volume_m3"], dt, f"{r['photos']['registered']}/8 registered"


def main(hs, work, seeds):
    print("| seed | true m³ | heapscan m³ | error % | s | pycolmap + Open3D m³ | error % | s | ours/theirs |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for seed in seeds:
        d = os.path.join(work, f"heap_{seed}")
        true = json.load(open(os.path.join(d, "truth", "scene.json")))["volume_m3"]
        images = os.path.join(d, "images")
        v1, t1, n1 = ours(hs, images, os.path.join(d, "truth", "scene.json"), os.path.join(work, f"peer_ours_{seed}"))
        v2, t2, n2 = peer(images, os.path.join(d, "truth"), os.path.join(work, f"peer_{seed}"))
        err = lambda v: f"{100 * (v / true - 1):+.1f}" if v else f"failed ({n1 if v is v1 else n2})"
        print(f"| {seed} | {true:.3f} | {v1 or 0:.3f} | {err(v1)} | {t1:.1f} | {v2 or 0:.3f} | {err(v2)} | {t2:.1f} | "
              f"{t1 / t2:.2f} |  <!-- {n1}; {n2} -->")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
