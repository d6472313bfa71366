"""Called by real_frames_vs_open3d.sh: heapscan's full-frame cloud against Open3D's on real RGB-D frames."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

hs, data, work = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
intrinsics = data / "camera_primesense.json"
intr = o3d.io.read_pinhole_camera_intrinsic(str(intrinsics))
other = data / "RGBD" / "other_formats"
# (name, colour, depth, Open3D factory, heapscan options matching that factory's scale and truncation)
frames = [
    (f"Redwood {i:05d}", data / "RGBD" / "color" / f"{i:05d}.jpg", data / "RGBD" / "depth" / f"{i:05d}.png",
     o3d.geometry.RGBDImage.create_from_color_and_depth, ["--depth-scale", "1000", "--truncation", "3.0"])
    for i in range(5)
] + [
    ("TUM", other / "TUM_color.png", other / "TUM_depth.png", o3d.geometry.RGBDImage.create_from_tum_format,
     ["--depth-scale", "5000", "--truncation", "4.0"]),
    ("SUN", other / "SUN_color.jpg", other / "SUN_depth.png", o3d.geometry.RGBDImage.create_from_sun_format,
     ["--encoding", "sun", "--truncation", "7.0"]),
    ("NYU", other / "NYU_color.ppm", other / "NYU_depth.pgm", o3d.geometry.RGBDImage.create_from_nyu_format,
     ["--encoding", "nyu", "--truncation", "7.0"]),
]
worst = 0.0
failed = 0
print(f"{'frame':<14} {'heapscan pts':>12} {'open3d pts':>11} {'max diff m':>11}")
for name, colour, depth, factory, opts in frames:
    if name == "NYU":
        # Open3D reads PGM through its own NYU tutorial helper; build the same uint16 image here.
        raw = depth.read_bytes()
        header_end = raw.index(b"\n", raw.index(b"65535")) + 1
        d = np.frombuffer(raw[header_end:], dtype=">u2").reshape(480, 640)
        depth_img = o3d.geometry.Image(d.astype(np.uint16))
        c = np.frombuffer(colour.read_bytes()[-640 * 480 * 3:], dtype=np.uint8).reshape(480, 640, 3)
        colour_img = o3d.geometry.Image(np.ascontiguousarray(c))
    else:
        depth_img, colour_img = o3d.io.read_image(str(depth)), o3d.io.read_image(str(colour))
    rgbd = factory(colour_img, depth_img, convert_rgb_to_intensity=False) if name != "NYU" else factory(colour_img, depth_img, convert_rgb_to_intensity=False)
    ref = np.asarray(o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr).points)
    out = work / name.replace(" ", "_")
    subprocess.run([hs, "cloud", "--depth", str(depth), "--intrinsics", str(intrinsics), "--out", str(out), *opts],
                   check=True, stdout=subprocess.DEVNULL)
    mine = np.asarray(o3d.io.read_point_cloud(str(out / "frame.ply")).points)
    # Open3D flips nothing here (identity extrinsic); both list valid pixels row by row.
    same = mine.shape == ref.shape
    diff = float(np.abs(mine - ref).max()) if same and len(ref) else float("inf")
    note = ""
    if name == "NYU" and same:
        # Open3D's NYU reader rounds the decoded depth to whole millimetres; we keep the exact value. Rounded
        # the same way, our depths must equal Open3D's.
        rounded = np.round(mine[:, 2] * 1000.0) / 1000.0
        z_diff = float(np.abs(rounded - ref[:, 2]).max())
        ok = z_diff <= 1e-6 and diff <= 0.0005 + 1e-6
        note = f"  (Open3D rounds NYU depth to mm; rounded z differs by {z_diff:.1e})"
    else:
        ok = same and diff <= 1e-6
        worst = max(worst, diff)
    failed += not ok
    print(f"{name:<14} {len(mine):>12} {len(ref):>11} {diff:>11.2e}{note}")
print(f"largest difference {worst:.2e} m (NYU aside); {len(frames) - failed} passed, {failed} failed")
sys.exit(1 if failed else 0)
