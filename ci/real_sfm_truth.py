"""Writes the Middlebury templeRing calibration (templeR_par.txt: name, K, R, t with P = K [R | t]) as a COLMAP
text model (cameras.txt, images.txt without points) and the shared K as Open3D pinhole JSON, for
`heapscan sfm --truth` and `--intrinsics`. The principal point is taken as given in heapscan's convention
(COLMAP's file gets + 0.5); only rotations and camera centres are compared.

    python3 ci/real_sfm_truth.py templeR_par.txt OUT_DIR
"""
import json
import math
import os
import sys


def quaternion(r):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = r[0][0] + r[1][1] + r[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return (0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s)
    i = max(range(3), key=lambda k: r[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i][i] - r[j][j] - r[k][k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[0] = (r[k][j] - r[j][k]) / s
    q[1 + i] = 0.25 * s
    q[1 + j] = (r[j][i] + r[i][j]) / s
    q[1 + k] = (r[k][i] + r[i][k]) / s
    return tuple(q)


def main(par, out):
    os.makedirs(out, exist_ok=True)
    lines = open(par).read().split("\n")
    n = int(lines[0])
    images = []
    for line in lines[1 : n + 1]:
        tok = line.split()
        name, v = tok[0], list(map(float, tok[1:]))
        k, r, t = v[0:9], [v[9:12], v[12:15], v[15:18]], v[18:21]
        images.append((name, k, r, t))
    k = images[0][1]
    with open(os.path.join(out, "cameras.txt"), "w") as f:
        f.write(f"1 PINHOLE 640 480 {k[0]} {k[4]} {k[2] + 0.5} {k[5] + 0.5}\n")
    with open(os.path.join(out, "images.txt"), "w") as f:
        for i, (name, _, r, t) in enumerate(images, 1):
            q = quaternion(r)
            f.write(f"{i} {q[0]} {q[1]} {q[2]} {q[3]} {t[0]} {t[1]} {t[2]} 1 {name}\n\n")
    open(os.path.join(out, "points3D.txt"), "w").close()
    intr = {"width": 640, "height": 480, "intrinsic_matrix": [k[0], 0, 0, 0, k[4], 0, k[2], k[5], 1]}
    json.dump(intr, open(os.path.join(out, "intrinsics.json"), "w"))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
