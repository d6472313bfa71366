"""The completed height field of each measured heap against its true volume, with the scale error taken out.

    python3 ci/completion_check.py EXAMPLE WORK MODE FIXTURE "SEEDS"

EXAMPLE is the release build of `heapscan-meshvol`'s `complete_cloud` example; WORK the folder that
`ci/scale_modes.sh` filled (WORK/out_MODE_SEED/{dense.ply,sparse/images.txt} and WORK/out_MODE_SEED.json, and
the fixtures WORK/FIXTURE_SEED/truth). Each heap's dense cloud is completed again (the environment's
FOOT_MARGIN and FOOT_HEIGHT, when set, override the completion's defaults); the true volume is brought into the
model's scale by the similarity of the estimated camera centres onto the true ones, so that what is printed is
the completion's and the surface's error, not the scale's. Prints per seed that error and the scale's own
(the estimated model against the true cameras), then the median |error| and mean error of the completion and
the median |error| of the scale.
"""
import json
import math
import statistics
import subprocess
import sys


def centres(path):
    """Camera centres by image name from a COLMAP images.txt."""
    out = {}
    lines = [l for l in open(path) if not l.startswith('#')]
    i = 0
    while i < len(lines):
        f = lines[i].split()
        if len(f) >= 10:
            qw, qx, qy, qz, tx, ty, tz = map(float, f[1:8])
            r = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                 [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                 [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
            t = [tx, ty, tz]
            out[f[9]] = [-sum(r[row][col] * t[row] for row in range(3)) for col in range(3)]
            i += 2
        else:
            i += 1
    return out


def spread(points):
    m = [sum(p[k] for p in points) / len(points) for k in range(3)]
    return sum((p[k] - m[k]) ** 2 for p in points for k in range(3))


def main():
    example, work, mode, fixture, seeds = sys.argv[1:6]
    errors, scales = [], []
    for s in seeds.split():
        report = json.load(open(f'{work}/out_{mode}_{s}.json'))
        heap, plane = report['heap'], report['heap']['plane']
        args = [example, f'{work}/out_{mode}_{s}/dense.ply', *map(str, plane['normal']), str(plane['offset']),
                *map(str, heap['centre']), str(heap['equivalent_radius'])]
        fields = subprocess.run(args, capture_output=True, text=True, check=True).stdout.split()
        observed, hidden = float(fields[1]), float(fields[3])
        est = centres(f'{work}/out_{mode}_{s}/sparse/images.txt')
        true = centres(f'{work}/{fixture}_{s}/truth/images.txt')
        names = sorted(set(est) & set(true))
        k = math.sqrt(spread([true[n] for n in names]) / spread([est[n] for n in names]))
        truth = report['truth']['volume_m3'] / k ** 3
        e = 100.0 * ((observed + hidden) / truth - 1.0)
        errors.append(e)
        scales.append(100.0 * (1.0 / k - 1.0))
        print(f'{s} completed {observed + hidden:.3f} (hidden {hidden:.3f}) true {truth:.3f} in the model\'s scale: '
              f'{e:+.1f} %; the scale {scales[-1]:+.2f} %')
    print(f'median |error| {statistics.median(abs(e) for e in errors):.1f} %, mean {statistics.mean(errors):+.1f} % '
          f'over {len(errors)}; the scale: median |error| {statistics.median(abs(x) for x in scales):.2f} %, '
          f'{min(scales):+.2f} to {max(scales):+.2f} %')


main()
