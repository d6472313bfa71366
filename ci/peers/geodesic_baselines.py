"""heapscan's k-means / GMM baselines against scikit-learn's on the same scenes. Called by geodesic_baselines.sh."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image
from sklearn.cluster import KMeans
from sklearn.mixture import GaussianMixture

hs, work = sys.argv[1], Path(sys.argv[2])
MAX_INSTANCES = 5


def quat_to_matrix(qw, qx, qy, qz):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])


def opening(scene, k, w, h):
    """Pixels whose ray passes the bin's opening at the walls' top and meets its floor (as heapscan's fixtures)."""
    p = scene["cam_from_world"]
    r = quat_to_matrix(p["qw"], p["qx"], p["qy"], p["qz"])
    t = np.array([p["tx"], p["ty"], p["tz"]])
    centre = -r.T @ t
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d_cam = np.stack([(u - k["cx"]) / k["fx"], (v - k["cy"]) / k["fy"], np.ones_like(u, dtype=float)], -1)
    d = d_cam @ r  # r.T applied to each row vector
    bx, by = scene["bin"]["inner_half_extent_m"]
    ok = np.ones((h, w), bool)
    for z in (scene["bin"]["wall_height_m"], 0.0):
        s = (z - centre[2]) / d[..., 2]
        x, y = centre[0] + s * d[..., 0], centre[1] + s * d[..., 1]
        ok &= (s > 0) & (np.abs(x) < bx) & (np.abs(y) < by)
    return ok


def score(assign, valid_idx, depth, labels, k):
    flat_labels = labels.ravel()
    tops = []
    for c in range(k):
        members = valid_idx[assign == c]
        if len(members):
            tops.append((depth.ravel()[members].min(), c, members))
    tops.sort(key=lambda x: x[0])
    ious = []
    for _, c, members in tops[:MAX_INSTANCES]:
        top = members[np.argmin(depth.ravel()[members])]
        truth = flat_labels[top]
        if truth == 0:
            ious.append(0.0)
            continue
        pred = np.zeros(flat_labels.shape, bool)
        pred[members] = True
        gt = flat_labels == truth
        ious.append((pred & gt).sum() / (pred | gt).sum())
    return ious


print(f"{'class':<12} {'kmeans ours':>12} {'kmeans sklearn':>15} {'gmm ours':>9} {'gmm sklearn':>12}")
for folder in sorted(p for p in work.iterdir() if p.is_dir()):
    ours = {r["method"]: r["mean_iou"] for r in json.loads(subprocess.run(
        [hs, "--json", "geodesic", "eval", "--scenes", str(folder)], check=True, capture_output=True, text=True).stdout)}
    theirs = {"kmeans": [], "gmm": []}
    for scene_dir in sorted(folder.glob("scene_*")):
        depth = np.asarray(Image.open(scene_dir / "depth.png"), dtype=np.float64) / 1000.0
        labels = np.asarray(Image.open(scene_dir / "labels.png")).astype(np.int64)
        intr = json.loads((scene_dir / "intrinsics.json").read_text())
        m = intr["intrinsic_matrix"]  # Open3D layout, column-major
        k = {"fx": m[0], "fy": m[4], "cx": m[6], "cy": m[7]}
        h, w = depth.shape
        roi = opening(json.loads((scene_dir / "scene.json").read_text()), k, w, h)
        valid = (depth > 0) & roi
        valid_idx = np.flatnonzero(valid.ravel())
        v, u = np.divmod(valid_idx, w)
        z = depth.ravel()[valid_idx]
        pts = np.stack([(u - k["cx"]) / k["fx"] * z, (v - k["cy"]) / k["fy"] * z, z], -1)
        n = len(np.unique(labels[labels > 0])) + 1
        theirs["kmeans"] += score(KMeans(n, n_init=1, random_state=0).fit_predict(pts), valid_idx, depth, labels, n)
        theirs["gmm"] += score(GaussianMixture(n, random_state=0).fit(pts).predict(pts), valid_idx, depth, labels, n)
    print(f"{folder.name:<12} {ours['kmeans']:>12.3f} {np.mean(theirs['kmeans']):>15.3f} {ours['gmm']:>9.3f} {np.mean(theirs['gmm']):>12.3f}", flush=True)
