"""Formats `heapscan --json info` output for ci/real_data.sh. Usage: real_data_report.py depth|mesh [CSV REL]"""
import csv
import json
import sys

reports = json.load(sys.stdin)
if sys.argv[1] == "depth":
    for r in reports:
        name = r["file"].split("/")[-1]
        print(f"{name}: {r['width']}x{r['height']}, valid {100 * r['valid_fraction']:.1f} %, "
              f"range {1000 * r['min_m']:.0f}-{1000 * r['max_m']:.0f} mm")
else:
    table = {row["file"]: row for row in csv.DictReader(open(sys.argv[2]))}
    rel = sys.argv[3]
    r, t = reports[0], table.get(sys.argv[3], {})
    print(f"{rel}: {r['kind']}, {r['faces']} faces (csv {t.get('faces', '?')}), "
          f"area {r['area_m2']:.6f} (csv {float(t.get('surface_area', 'nan')):.6f})")
