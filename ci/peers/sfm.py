"""Side by side: heapscan sfm, COLMAP (Debian package, CPU SIFT) and pycolmap on the same heap photo sets, each
with its defaults and COLMAP with the few-view tuning of the issue (affine shape + domain-size pooling, 16k
features, guided matching, relaxed initialisation). Prints registered images, rotation and centre errors
against the true cameras and wall time, and our time over each peer's.

    python ci/peers/sfm.py HEAPSCAN_BIN WORK_DIR SET...
"""
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np


def quat_to_rot(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def read_images(path):
    """name -> (R, t) of a COLMAP images.txt."""
    out = {}
    lines = [l for l in open(path) if not l.startswith("#")]
    for k in range(0, len(lines), 2):
        t = lines[k].split()
        if len(t) < 10:
            continue
        out[t[9]] = (quat_to_rot(list(map(float, t[1:5]))), np.array(list(map(float, t[5:8]))))
    return out


def umeyama(src, dst):
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, s, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1
    r = u @ d @ vt
    scale = np.trace(np.diag(s) @ d) / (a ** 2).sum(1).mean()
    return scale, r, md - scale * r @ ms


def errors(model_images, truth_images):
    names = sorted(set(model_images) & set(truth_images))
    if len(names) < 3:
        return None
    ang = lambda r: np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    rot = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            ri, rj = model_images[names[i]][0], model_images[names[j]][0]
            ti, tj = truth_images[names[i]][0], truth_images[names[j]][0]
            rot.append(ang((rj @ ri.T) @ (tj @ ti.T).T))
    centre = lambda m, n: -m[n][0].T @ m[n][1]
    src = np.array([centre(model_images, n) for n in names])
    dst = np.array([centre(truth_images, n) for n in names])
    s, r, t = umeyama(src, dst)
    d = np.linalg.norm((s * (r @ src.T)).T + t - dst, axis=1)
    size = np.linalg.norm(dst.max(0) - dst.min(0))
    return {"registered": len(names), "rot_mean": float(np.mean(rot)), "rot_max": float(np.max(rot)),
            "centre_pct": float(100 * d.mean() / size)}


def best_colmap_model(sparse, txt):
    """The largest of COLMAP's models, as text; None when there is none."""
    if not os.path.isdir(sparse) or not os.listdir(sparse):
        return None
    best, best_n = None, -1
    for m in sorted(os.listdir(sparse)):
        out = os.path.join(txt, m)
        os.makedirs(out, exist_ok=True)
        subprocess.run(["colmap", "model_converter", "--input_path", os.path.join(sparse, m), "--output_path", out,
                        "--output_type", "TXT"], check=True, capture_output=True)
        n = len(read_images(os.path.join(out, "images.txt")))
        if n > best_n:
            best, best_n = out, n
    return os.path.join(best, "images.txt")


def run_colmap(images, work, tuned):
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(os.path.join(work, "sparse"))
    db = os.path.join(work, "db.db")
    extract = ["colmap", "feature_extractor", "--database_path", db, "--image_path", images,
               "--ImageReader.single_camera", "1", "--SiftExtraction.use_gpu", "0"]
    match = ["colmap", "exhaustive_matcher", "--database_path", db, "--SiftMatching.use_gpu", "0"]
    mapper = ["colmap", "mapper", "--database_path", db, "--image_path", images, "--output_path",
              os.path.join(work, "sparse")]
    if tuned:
        extract += ["--SiftExtraction.estimate_affine_shape", "1", "--SiftExtraction.domain_size_pooling", "1",
                    "--SiftExtraction.max_num_features", "16384"]
        match += ["--SiftMatching.guided_matching", "1"]
        mapper += ["--Mapper.init_min_tri_angle", "4", "--Mapper.init_min_num_inliers", "50",
                   "--Mapper.abs_pose_min_num_inliers", "15", "--Mapper.ba_refine_principal_point", "0"]
    t = time.time()
    for cmd in (extract, match, mapper):
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            reason = [l for l in (p.stdout + p.stderr).splitlines() if l.strip()][-2:]
            print(f"colmap {cmd[1]} failed: {' / '.join(reason)}", file=sys.stderr)
            return None, time.time() - t
    dt = time.time() - t
    return best_colmap_model(os.path.join(work, "sparse"), os.path.join(work, "txt")), dt


def run_pycolmap(images, work):
    import pycolmap
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    db = os.path.join(work, "db.db")
    t = time.time()
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE)
    pycolmap.match_exhaustive(db)
    maps = pycolmap.incremental_mapping(db, images, work)
    dt = time.time() - t
    if not maps:
        return None, dt
    best = max(maps.values(), key=lambda r: r.num_reg_images())
    out = os.path.join(work, "txt")
    os.makedirs(out, exist_ok=True)
    best.write_text(out)
    return os.path.join(out, "images.txt"), dt


def run_heapscan(hs, images, work):
    t = time.time()
    p = subprocess.run([hs, "--json", "sfm", "--images", images, "--out", work], capture_output=True, text=True)
    dt = time.time() - t
    return (os.path.join(work, "images.txt") if p.returncode == 0 else None), dt


def main(hs, work, sets):
    print(f"{'set':<14} {'tool':<18} {'registered':>10} {'rot mean°':>10} {'rot max°':>9} {'centre %':>9} {'seconds':>8} {'ours/theirs':>11}")
    for name in sets:
        d = os.path.join(work, name)
        truth = read_images(os.path.join(d, "truth", "images.txt"))
        images = os.path.join(d, "images")
        rows = []
        path, dt = run_heapscan(hs, images, os.path.join(d, "heapscan"))
        rows.append(("heapscan", path, dt))
        for tuned in (False, True):
            path, t = run_colmap(images, os.path.join(d, "colmap_tuned" if tuned else "colmap"), tuned)
            rows.append(("colmap 3.8 tuned" if tuned else "colmap 3.8", path, t))
        try:
            path, t = run_pycolmap(images, os.path.join(d, "pycolmap"))
            rows.append(("pycolmap", path, t))
        except Exception as e:  # noqa: BLE001 - a peer that fails is reported, not fatal
            print(f"pycolmap failed: {e}", file=sys.stderr)
        ours = rows[0][2]
        for tool, path, t in rows:
            e = errors(read_images(path), truth) if path and os.path.exists(path) else None
            ratio = "" if tool == "heapscan" else f"{ours / t:.2f}"
            if e:
                print(f"{name:<14} {tool:<18} {e['registered']:>7}/{len(truth):<2} {e['rot_mean']:>10.3f} {e['rot_max']:>9.3f} {e['centre_pct']:>9.3f} {t:>8.1f} {ratio:>11}")
            else:
                print(f"{name:<14} {tool:<18} {'failed':>10} {'':>10} {'':>9} {'':>9} {t:>8.1f} {ratio:>11}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
