"""Checks that Open3D and pycocotools read heapscan's files. Called by external_readers.sh with the work folder."""
import json
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
from PIL import Image
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

work = Path(sys.argv[1])
passed = failed = 0


def check(ok, what):
    global passed, failed
    if ok:
        passed += 1
    else:
        failed += 1
        print(f"FAIL: {what}")


def parse_ascii_ply(path):
    """Our own reading of the ASCII PLY, independent of Open3D: x y z nx ny nz red green blue per line."""
    lines = path.read_text().splitlines()
    body = lines[lines.index("end_header") + 1:]
    return np.array([[float(v) for v in line.split()] for line in body if line.strip()])


for name in ["sphere", "torus"]:
    ref = parse_ascii_ply(work / f"{name}_ascii.ply")
    for suffix in ["ascii.ply", "binary.ply", "ascii.pcd", "binary.pcd"]:
        path = work / f"{name}_{suffix}"
        pc = o3d.io.read_point_cloud(str(path))
        pts = np.asarray(pc.points)
        check(pts.shape == (len(ref), 3), f"{path.name}: {pts.shape} points, expected {len(ref)}")
        if pts.shape != (len(ref), 3):
            continue
        check(np.abs(pts - ref[:, 0:3]).max() < 1e-6, f"{path.name}: positions differ")
        check(pc.has_normals() and np.abs(np.asarray(pc.normals) - ref[:, 3:6]).max() < 1e-6, f"{path.name}: normals")
        colours = np.round(np.asarray(pc.colors) * 255.0)
        check(pc.has_colors() and np.abs(colours - ref[:, 6:9]).max() < 0.5, f"{path.name}: colours")
    print(f"open3d {o3d.__version__}: {name} cloud of {len(ref)} points read identically from PLY/PCD, ASCII/binary")

coco_path = work / "rgbd" / "coco.json"
coco = COCO(str(coco_path))
masks = 0
for img in coco.dataset["images"]:
    folder = work / "rgbd" / Path(img["file_name"]).parent
    labels = np.array(Image.open(folder / "labels.png"))
    truth = json.loads((folder / "scene.json").read_text())
    ids = [i["id"] for i in truth["instances"] if i["visible_pixels"] > 0]
    anns = coco.loadAnns(coco.getAnnIds(imgIds=[img["id"]]))
    check(len(anns) == len(ids), f"image {img['id']}: {len(anns)} annotations for {len(ids)} visible instances")
    for ann in anns:
        m = coco.annToMask(ann).astype(bool)
        matches = [i for i in ids if np.array_equal(labels == i, m)]
        check(len(matches) == 1, f"annotation {ann['id']} matches no label exactly")
        check(int(mask_utils.area(ann["segmentation"])) == int(m.sum()) == int(ann["area"]), f"annotation {ann['id']}: area")
        bbox = mask_utils.toBbox(ann["segmentation"]).tolist()
        check(np.allclose(bbox, ann["bbox"]), f"annotation {ann['id']}: bbox {bbox} vs {ann['bbox']}")
        masks += 1
print(f"pycocotools: {masks} RLE masks decoded, each equal to its label image's pixels")
print(f"{passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
