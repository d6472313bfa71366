#!/usr/bin/env python3
"""Writes the small seed inputs of the fuzz targets that no heapscan command writes: a PyTorch zip checkpoint,
a safetensors detector with heapscan's metadata, a ROS camera_info YAML and a batch manifest.

    python3 ci/fuzz_seeds.py SEEDS_DIR

Each goes to SEEDS_DIR/<target>/; ci/fuzz.sh adds the files that `heapscan fixtures` writes. Standard library
only: the pickle is written opcode by opcode, as torch.save lays out a state dict (protocol 2), so that no
torch is needed.
"""
import json
import os
import struct
import sys
import zipfile


def unicode(s):
    b = s.encode()
    return b"X" + struct.pack("<I", len(b)) + b


def tensor_pickle(name, rows, cols, key):
    """{name: tensor rows × cols of float storage `key`} as torch.save pickles it."""
    p = b"\x80\x02}q\x00(" + unicode(name)
    p += b"ctorch._utils\n_rebuild_tensor_v2\nq\x01("
    p += b"(" + unicode("storage") + b"ctorch\nFloatStorage\nq\x02" + unicode(key) + unicode("cpu")
    p += b"K" + bytes([rows * cols]) + b"tq\x03Q"
    p += b"K\x00K" + bytes([rows]) + b"K" + bytes([cols]) + b"\x86K" + bytes([cols]) + b"K\x01\x86\x89"
    p += b"ccollections\nOrderedDict\n)Rtq\x04R"
    p += b"u."
    return p


def write(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def main():
    seeds = sys.argv[1]
    # PyTorch: a state dict of one 2 × 3 tensor, stored (torch.save does not compress).
    pth = os.path.join(seeds, "pth", "state_dict.pth")
    os.makedirs(os.path.dirname(pth), exist_ok=True)
    with zipfile.ZipFile(pth, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", tensor_pickle("backbone.body.conv1.weight", 2, 3, "0"))
        z.writestr("archive/data/0", struct.pack("<6f", 1, 2, 3, 4, 5, 6))
        z.writestr("archive/version", "3\n")

    # safetensors: one tensor and the metadata a heapscan-trained detector carries.
    meta = {"class_names": ["carrot", "taro"], "min_size": 240, "max_size": 320,
            "anchor_sizes": [16, 32, 64, 128, 256]}
    header = {"__metadata__": {"heapscan.detector": json.dumps(meta)},
              "backbone.conv1.weight": {"dtype": "F32", "shape": [2, 3], "data_offsets": [0, 24]}}
    h = json.dumps(header).encode()
    write(os.path.join(seeds, "safetensors", "detector.safetensors"),
          struct.pack("<Q", len(h)) + h + struct.pack("<6f", 1, 2, 3, 4, 5, 6))

    # ROS camera_info, block and flow styles.
    yaml = """image_width: 640
image_height: 480
camera_name: camera
camera_matrix:
  rows: 3
  cols: 3
  data: [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.01, -0.02, 0.0, 0.0, 0.0]
"""
    write(os.path.join(seeds, "intrinsics_yaml", "camera_info.yaml"), yaml.encode())

    # A batch manifest.
    manifest = {"heaps": [{"id": "dump-1", "images": "dump-1/images", "marker_size_m": 0.25},
                          {"id": "dump-2", "images": "dump-2/images"}]}
    write(os.path.join(seeds, "batch_manifest", "heaps.json"), json.dumps(manifest, indent=1).encode())


if __name__ == "__main__":
    main()
