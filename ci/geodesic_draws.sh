#!/usr/bin/env bash
# The few-shot segmentation table over many independent draws of scenes, so that which side of the paper's
# Table I a class stands is not one draw's luck: for each draw and each of the four `bin` fixture classes, 3
# training scenes (a fourth for early stopping) and TEST held-out scenes of a fresh seed, the default
# (accurate) preset, the paper's procedure and the k-means / GMM / watershed baselines; then, per class and
# method, the mean IoU (the paper's protocol) as mean ± standard deviation over the draws beside the paper's
# figure, mean − 1 sd, ms per instance and training seconds. By hand:
#
#   bash ci/geodesic_draws.sh [WORK_DIR] [DRAWS] [TEST] [WIDTH HEIGHT]
#
# Defaults: 5 draws, 30 test scenes per class, 640 × 480. Draw d trains on seed 1000 + d and tests on 2000 + d.
set -euo pipefail
work="${1:-$(mktemp -d)}"
draws="${2:-5}"
test_count="${3:-30}"
width="${4:-640}"
height="${5:-480}"
source "$(dirname "$0")/heapscan-bin.sh"
mkdir -p "$work"
results="$work/results.jsonl"
: > "$results"
for d in $(seq 1 "$draws"); do
  for class in carrot taro chicken fried_food; do
    dir="$work/draw_$d/$class"
    common=(--class "$class" --items-min 8 --items-max 15 --width "$width" --height "$height")
    "$hs" fixtures bin --out "$dir/train" --count 4 --seed $((1000 + d)) "${common[@]}" > /dev/null
    "$hs" fixtures bin --out "$dir/test" --count "$test_count" --seed $((2000 + d)) "${common[@]}" > /dev/null
    "$hs" --json geodesic train --scenes "$dir/train/scene_0001" "$dir/train/scene_0002" "$dir/train/scene_0003" \
      --validation "$dir/train/scene_0004" --class "$class" --out "$dir/model.safetensors" > "$dir/train.json"
    "$hs" --json geodesic eval --model "$dir/model.safetensors" --scenes "$dir/test" > "$dir/eval.json"
    "$hs" --json geodesic eval --method geodesic --preset paper --model "$dir/model.safetensors" \
      --scenes "$dir/test" > "$dir/paper.json"
    python3 - "$d" "$class" "$dir" >> "$results" <<'EOF'
import json, sys
d, cls, dir = sys.argv[1], sys.argv[2], sys.argv[3]
train = json.load(open(f"{dir}/train.json"))
for name, path in (("default", "eval.json"), ("paper procedure", "paper.json")):
    for r in json.load(open(f"{dir}/{path}")):
        method = r["method"] if isinstance(r["method"], str) else json.dumps(r["method"])
        label = name if method.lower() == "geodesic" else method.lower()
        if name == "paper procedure" and label != name:
            continue
        print(json.dumps({"draw": int(d), "class": cls, "method": label, "mean_iou": r["mean_iou"],
                          "ms_per_instance": r["ms_per_instance"], "train_s": train["seconds"]}))
EOF
    echo "draw $d $class: $(grep -c "\"draw\": $d, \"class\": \"$class\"" "$results") rows" >&2
  done
done
python3 - "$results" "$draws" "$test_count" <<'EOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
paper = {"carrot": 0.807, "taro": 0.844, "chicken": 0.851, "fried_food": 0.944}
print(f"{sys.argv[2]} draws, 3 training and {sys.argv[3]} test scenes per class and draw; mean IoU over the draws")
print(f"{'class':<11} {'method':<16} {'mean':>6} {'sd':>6} {'mean-sd':>8} {'paper':>6} {'ms/inst':>8} {'train s':>8}")
for cls in paper:
    for method in ("default", "paper procedure", "kmeans", "gmm", "watershed"):
        r = [x for x in rows if x["class"] == cls and x["method"] == method]
        if not r:
            continue
        ious = [x["mean_iou"] for x in r]
        m = statistics.mean(ious)
        sd = statistics.stdev(ious) if len(ious) > 1 else 0.0
        ms = statistics.mean(x["ms_per_instance"] for x in r)
        train = statistics.mean(x["train_s"] for x in r)
        mark = " ≥" if method == "default" and m >= paper[cls] else ""
        print(f"{cls:<11} {method:<16} {m:6.3f} {sd:6.3f} {m - sd:8.3f} {paper[cls]:6.3f} {ms:8.2f} {train:8.1f}{mark}")
EOF
