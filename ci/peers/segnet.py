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


if __name__ == "__main__":
    main()
