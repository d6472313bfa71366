"""Cascade Mask R-CNN R50-FPN at 640x480 on the CPU: PyTorch (torchvision ops, mmdetection's test path as
ci/segnet_parity/make_goldens.py writes it) against `heapscan detect`, the same seeded random weights and image.

Usage: python segnet.py WORK HEAPSCAN_BINARY [REPEAT]
Prints both medians (ms per frame) and our time over theirs; torch uses as many threads as this machine has cores,
as rayon does.
"""

import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "segnet_parity"))
import make_goldens as g  # noqa: E402

import torch  # noqa: E402
from PIL import Image  # noqa: E402

# Full width: ResNet-50, FPN 256, 1024-d box heads, the food paper's 13 classes, 640x480 kept at its size.
g.STEM, g.PLANES, g.FPN_CHANNELS, g.REPRESENTATION, g.CLASSES = 64, (64, 128, 256, 512), 256, 1024, 13
g.IMAGE_W, g.IMAGE_H, g.MIN_SIZE, g.MAX_SIZE = 640, 480, 480, 640


def main():
    work = pathlib.Path(sys.argv[1])
    binary = sys.argv[2]
    repeat = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    work.mkdir(parents=True, exist_ok=True)
    threads = os.cpu_count() or 1
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    pixels = g.synthetic_image(7)
    Image.fromarray(pixels).save(work / "frame.png")
    img = torch.from_numpy(pixels).permute(2, 0, 1).float() / 255.0
    model = g.CascadeMm()
    with torch.no_grad():
        g.randomise(model, torch.Generator().manual_seed(3))
    model.eval()
    ckpt = work / "cascade_r50_fpn.pth"
    torch.save({"meta": {}, "state_dict": model.state_dict()}, ckpt)
    g.run_cascade(model, img)  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = g.run_cascade(model, img)
        times.append((time.perf_counter() - t) * 1e3)
    theirs = statistics.median(times)
    res = subprocess.run(
        [binary, "--json", "detect", "--model", str(ckpt), "--image", str(work / "frame.png"), "--out",
         str(work / "ours"), "--min-size", "480", "--max-size", "640", "--repeat", str(repeat), "--no-overlay"],
        check=True, capture_output=True, text=True,
    )
    ours = json.loads(res.stdout)["median_ms"]
    det = json.loads((work / "ours" / "detections.json").read_text())
    print(f"threads {threads}; torch {torch.__version__}")
    # The same detections? Each of PyTorch's matched by one of ours of the same class within 0.05 px and 1e-4.
    matched, worst_px = 0, 0.0
    for box, label, score in zip(out["det_boxes"].tolist(), out["det_labels"].tolist(), out["det_scores"].tolist()):
        best = None
        for d in det:
            x, y, w, h = d["bbox"]
            dist = max(abs(x - box[0]), abs(y - box[1]), abs(x + w - box[2]), abs(y + h - box[3]))
            if d["category_id"] == label + 1 and abs(d["score"] - score) < 1e-4 and (best is None or dist < best):
                best = dist
        if best is not None and best < 0.05:
            matched += 1
            worst_px = max(worst_px, best)
    print(f"detections: torch {len(out['det_scores'])}, heapscan {len(det)}, {matched} of torch's matched "
          f"(largest box difference {worst_px:.4f} px)")
    print(f"cascade R50-FPN 640x480: heapscan {ours:.0f} ms, PyTorch {theirs:.0f} ms per frame (medians of {repeat}); "
          f"ours/theirs {ours / theirs:.2f}")
    print("PyTorch per stage, best of " + str(repeat) + " (ms): " + stage_times(model, img, repeat))


def stage_times(model, img, repeat):
    """PyTorch's time per stage on the frame, best of `repeat` (compare: segnet/examples/profile.rs)."""
    import torch.nn.functional as F
    from torchvision.models.detection.transform import GeneralizedRCNNTransform

    transform = GeneralizedRCNNTransform(g.MIN_SIZE, g.MAX_SIZE, g.MEAN, g.STD)
    best = [float("inf")] * 4
    with torch.no_grad():
        x = transform([img])[0].tensors
        for _ in range(repeat):
            t0 = time.perf_counter()
            ps = model.neck(model.backbone(x))
            t1 = time.perf_counter()
            for p in ps:
                t = F.relu(model.rpn_head.rpn_conv(p))
                model.rpn_head.rpn_cls(t), model.rpn_head.rpn_reg(t)
            t2 = time.perf_counter()
            rois = torch.tensor([[10.0, 10, 200, 150]]).repeat(1000, 1) + torch.rand(1000, 4) * 50
            for s in range(3):
                model.roi_head.bbox_head[s](g.mm_pool(ps[:4], rois, 7))
            t3 = time.perf_counter()
            pooled = g.mm_pool(ps[:4], rois[:100], 14)
            for s in range(3):
                model.roi_head.mask_head[s](pooled).sigmoid()
            t4 = time.perf_counter()
            best = [min(b, v) for b, v in zip(best, [t1 - t0, t2 - t1, t3 - t2, t4 - t3])]
    names = ["backbone+fpn", "rpn heads", "3 box stages with RoIAlign (1000 RoIs)", "100 masks, 3 heads"]
    return " | ".join(f"{n} {1e3 * b:.0f}" for n, b in zip(names, best))


if __name__ == "__main__":
    main()
