"""heapscan against Open3D on depth -> cloud, normals and voxel downsampling; external readers of our outputs.
Called by depth_cloud.sh with the heapscan binary and the work folder."""
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

hs, work = sys.argv[1], Path(sys.argv[2])
scene = work / "rgbd" / "scene_0001"
RUNS = 7
passed = failed = 0


def check(ok, what):
    global passed, failed
    passed += bool(ok)
    failed += not ok
    if not ok:
        print(f"FAIL: {what}")


def run_json(*args):
    out = subprocess.run([hs, "--json", *map(str, args)], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def median_ours(field, *args):
    return statistics.median(run_json(*args)[field] for _ in range(RUNS))


def median_theirs(fn):
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


k = json.loads((scene / "intrinsics.json").read_text())
m = k["intrinsic_matrix"]
intr = o3d.camera.PinholeCameraIntrinsic(k["width"], k["height"], m[0], m[4], m[6], m[7])
depth_np = np.array(Image.open(scene / "depth.png")).astype(np.uint16)
labels = np.array(Image.open(scene / "labels.png")).astype(np.uint16)
depth_img = o3d.geometry.Image(depth_np)

rows = []
# Full frame: our in-process time (library call, median of 100 in one process, reusing the output buffer, as reported) against Open3D's call.
ours = median_ours("extract_ms_per_frame", "cloud", "--depth", scene / "depth.png", "--intrinsics", scene / "intrinsics.json",
                   "--out", work / "full", "--format", "ply", "--repeat", 100) / 1000.0
theirs = median_theirs(lambda: o3d.geometry.PointCloud.create_from_depth_image(depth_img, intr, depth_scale=1000.0, depth_trunc=1000.0))
rows.append(("full frame 640x480", ours, theirs))

# Our full-frame cloud equals Open3D's (same pixels, same order) to 1e-6 m.
ref = np.asarray(o3d.geometry.PointCloud.create_from_depth_image(depth_img, intr, depth_scale=1000.0, depth_trunc=1000.0).points)
mine = np.asarray(o3d.io.read_point_cloud(str(work / "full" / "frame.ply")).points)
check(mine.shape == ref.shape and np.abs(mine - ref).max() < 1e-6, f"full frame differs from Open3D: {mine.shape} vs {ref.shape}")

# Ten masks: ours (one call for all) against one Open3D call per masked depth.
ids = [i for i in np.unique(labels) if i != 0]
masked = [o3d.geometry.Image(np.where(labels == i, depth_np, 0).astype(np.uint16)) for i in ids]
ours = median_ours("extract_ms_per_frame", "cloud", "--depth", scene / "depth.png", "--masks", scene / "labels.png",
                   "--intrinsics", scene / "intrinsics.json", "--color", scene / "color.png", "--classes", scene / "scene.json",
                   "--out", work / "masks", "--format", "ply", "--format", "pcd", "--format", "mcap", "--repeat", 100) / 1000.0
theirs = median_theirs(lambda: [o3d.geometry.PointCloud.create_from_depth_image(d, intr, depth_scale=1000.0, depth_trunc=1000.0) for d in masked])
rows.append((f"{len(ids)} masks (depth route)", ours, theirs))

cloud = work / "shapes" / "sphere_cloud.ply"
pcd = o3d.io.read_point_cloud(str(cloud))


def o3d_normals():
    p = o3d.geometry.PointCloud(pcd)
    p.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=30))
    p.orient_normals_towards_camera_location(np.zeros(3))


ours = median_ours("seconds", "normals", cloud, work / "n.ply", "--k", "30")
rows.append(("normals 100k, k=30", ours, median_theirs(o3d_normals)))
ours = median_ours("seconds", "downsample", cloud, work / "v.ply", "--voxel", "0.01")
rows.append(("voxel 100k, 1 cm", ours, median_theirs(lambda: pcd.voxel_down_sample(0.01))))

print(f"open3d {o3d.__version__}; median of {RUNS} runs")
print(f"{'step':<26} {'heapscan ms':>12} {'open3d ms':>10} {'ratio':>7}")
for name, a, b in rows:
    print(f"{name:<26} {1000 * a:>12.3f} {1000 * b:>10.3f} {a / b:>7.2f}")

# External readers: Open3D reads our per-class files; MCAP decodes to the same points and centroids.
summary = json.loads((work / "masks" / "summary.json").read_text())
for c in summary["classes"]:
    stem = work / "masks" / f"class_{c['class_id']}_{c['class']}"
    a = np.asarray(o3d.io.read_point_cloud(str(stem) + ".ply").points)
    b = np.asarray(o3d.io.read_point_cloud(str(stem) + ".pcd").points)
    check(len(a) == c["points"] and np.array_equal(a, b), f"class {c['class']}: PLY/PCD read by Open3D")
centroids = {i["id"]: i["summary"]["centroid"] for i in summary["instances"] if i["summary"]}
decoded_clouds = decoded_markers = 0
with open(work / "masks" / "clouds.mcap", "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, msg in reader.iter_decoded_messages():
        if schema.name == "sensor_msgs/msg/PointCloud2":
            class_id = int(channel.topic.rsplit("_", 1)[1])
            c = next(c for c in summary["classes"] if c["class_id"] == class_id)
            rec = np.frombuffer(bytes(msg.data), dtype=np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("label", "<u4")]))
            ply = np.asarray(o3d.io.read_point_cloud(str(work / "masks" / f"class_{class_id}_{c['class']}.ply")).points)
            xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
            check(msg.width * msg.height == len(ply) and np.abs(xyz - ply).max() < 1e-6, f"{channel.topic}: points differ")
            decoded_clouds += 1
        elif schema.name == "visualization_msgs/msg/MarkerArray":
            check(msg.markers[0].action == 3, "DELETEALL first")
            for mk in msg.markers[1:]:
                if mk.ns == "centroids":
                    p = mk.pose.position
                    check(np.allclose([p.x, p.y, p.z], centroids[mk.id], atol=1e-6), f"marker {mk.id} centroid")
                    decoded_markers += 1
check(decoded_markers == len(centroids), f"{decoded_markers} centroid markers for {len(centroids)} instances")
print(f"mcap-ros2: {decoded_clouds} PointCloud2 and {decoded_markers} centroid markers decoded, equal to our files")
print(f"{passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
