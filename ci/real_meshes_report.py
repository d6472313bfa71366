"""Compares `heapscan --json measure` output with volumes.csv. Called by real_meshes.sh."""
import csv
import json
import sys

table = {row["file"]: row for row in csv.DictReader(open(sys.argv[1]))}
reports = json.load(sys.stdin)
passed = failed = 0
print(f"{'mesh':<48} {'watertight':>10} {'volume':>16} {'csv volume':>16} {'rel diff':>9}")
for r in reports:
    rel = next(k for k in table if r["file"].endswith(k))
    row, rep = table[rel], r["report"]
    csv_tight = row["watertight"] == "True"
    ours_tight = rep["topology"]["watertight"]
    ok = ours_tight == csv_tight
    vol, diff = rep["volume_m3"], None
    if csv_tight and vol is not None:
        ref = float(row["volume_divergence_trimesh"])
        diff = abs(vol - ref) / abs(ref)
        ok = ok and diff <= 1e-9
    passed += ok
    failed += not ok
    vs = f"{vol:.10g}" if vol is not None else "open"
    ds = f"{diff:.1e}" if diff is not None else "-"
    print(f"{rel:<48} {str(ours_tight):>10} {vs:>16} {float(row['volume_divergence_trimesh']):>16.10g} {ds:>9}{'' if ok else '  FAIL'}")
print(f"{passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
