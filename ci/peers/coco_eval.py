"""`heapscan detect eval` against pycocotools' COCOeval on the same ground truth and results.

Ground truth: `heapscan fixtures rgbd` scenes (COCO with RLE masks); a few annotations are turned into crowd
regions. Results: seeded perturbations of the truth (masks shifted, eroded or dilated, some dropped, some given
the wrong class) plus false positives, with random scores, so that every branch of the matching is exercised.

Usage: python coco_eval.py WORK HEAPSCAN_BINARY
Prints the twelve numbers of both tools for masks and boxes and the largest difference; exits 1 above 0.001.
"""

import contextlib
import io
import json
import pathlib
import subprocess
import sys

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

TOLERANCE = 0.001


def perturb(gt, rng):
    images = {im["id"]: im for im in gt["images"]}
    cats = [c["id"] for c in gt["categories"]]
    results = []
    for ann in gt["annotations"]:
        if rng.random() < 0.1:
            ann["iscrowd"] = 1  # a crowd region: matched any number of times, never counted
            continue
        if rng.random() < 0.15:
            continue  # missed
        m = mask_utils.decode(ann["segmentation"]).astype(bool)
        kind = rng.integers(0, 3)
        if kind == 0:
            m = np.roll(m, (int(rng.integers(-4, 5)), int(rng.integers(-4, 5))), axis=(0, 1))
        elif kind == 1:
            for _ in range(int(rng.integers(1, 4))):
                m = m & np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1)
        else:
            for _ in range(int(rng.integers(1, 4))):
                m = m | np.roll(m, 1, 0) | np.roll(m, -1, 0) | np.roll(m, 1, 1) | np.roll(m, -1, 1)
        if not m.any():
            continue
        cat = ann["category_id"] if rng.random() > 0.1 else int(rng.choice(cats))
        results.append((ann["image_id"], cat, m, float(rng.random())))
    for im in gt["images"]:
        for _ in range(int(rng.integers(0, 4))):
            h, w = im["height"], im["width"]
            m = np.zeros((h, w), bool)
            x, y = int(rng.integers(0, w - 10)), int(rng.integers(0, h - 10))
            m[y:y + int(rng.integers(3, 60)), x:x + int(rng.integers(3, 60))] = True
            results.append((im["id"], int(rng.choice(cats)), m, float(rng.random()) * 0.7))
    out = []
    for image_id, cat, m, score in results:
        rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        bbox = [float(v) for v in mask_utils.toBbox(rle)]
        rle["counts"] = rle["counts"].decode("ascii")
        out.append({"image_id": image_id, "category_id": cat, "score": round(score, 6), "bbox": bbox,
                    "segmentation": rle})
    assert all(images[r["image_id"]] for r in out)
    return out


def pycocotools_stats(gt_path, res_path, iou_type):
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO(str(gt_path))
        dt = coco.loadRes(str(res_path))
        ev = COCOeval(coco, dt, iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return list(ev.stats)


def main():
    work = pathlib.Path(sys.argv[1])
    binary = sys.argv[2]
    subprocess.run([binary, "fixtures", "rgbd", "--out", str(work / "rgbd"), "--count", "30", "--seed", "11"],
                   check=True, capture_output=True)
    gt = json.loads((work / "rgbd" / "coco.json").read_text())
    rng = np.random.default_rng(5)
    results = perturb(gt, rng)
    gt_path, res_path = work / "gt.json", work / "results.json"
    gt_path.write_text(json.dumps(gt))
    res_path.write_text(json.dumps(results))
    ours = json.loads(subprocess.run(
        [binary, "--json", "detect", "eval", "--coco", str(gt_path), "--results", str(res_path)],
        check=True, capture_output=True, text=True).stdout)
    names = ["AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl"]
    keys = ["ap", "ap50", "ap75", "ap_small", "ap_medium", "ap_large", "ar1", "ar10", "ar100", "ar_small",
            "ar_medium", "ar_large"]
    worst = 0.0
    crowd = sum(a.get("iscrowd", 0) for a in gt["annotations"])
    print(f"{len(gt['images'])} images, {len(gt['annotations'])} annotations ({crowd} crowd), {len(results)} results")
    for iou_type in ["segm", "bbox"]:
        theirs = pycocotools_stats(gt_path, res_path, iou_type)
        mine = [ours[iou_type][k] for k in keys]
        diffs = [abs(a - b) for a, b in zip(mine, theirs)]
        worst = max(worst, max(diffs))
        print(f"{iou_type}: " + "  ".join(f"{n} {a:.4f}/{b:.4f}" for n, a, b in zip(names, mine, theirs)))
        print(f"{iou_type}: largest difference heapscan − pycocotools {max(diffs):.2e}")
    print(f"largest difference {worst:.2e} (tolerance {TOLERANCE})")
    sys.exit(0 if worst <= TOLERANCE else 1)


if __name__ == "__main__":
    main()
