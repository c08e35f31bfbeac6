"""compare_metrics.py BEFORE.json AFTER.json: accuracy figures equal (relative 1e-6), timings listed.

Keys are compared after the spelling change centre -> center; a key counts as a timing when its
name says so (_ms, time, seconds, cycle_s). Exit 1 when an accuracy figure differs.
"""

import json
import math
import sys


def load(path: str) -> dict:
    with open(path) as file:
        return {key.replace("centre", "center"): value for key, value in json.load(file).items()}


def is_timing(key: str) -> bool:
    return any(part in key for part in ("_ms", "ms_", "time", "seconds", "cycle_s"))


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9) or (math.isnan(a) and math.isnan(b))
    return a == b


before, after = load(sys.argv[1]), load(sys.argv[2])
differences = 0
for key in sorted(set(before) | set(after)):
    if key not in before or key not in after:
        print(f"only {'after' if key in after else 'before'}: {key}")
        differences += 1
    elif is_timing(key):
        print(f"timing {key}: {before[key]} -> {after[key]}")
    elif not same(before[key], after[key]):
        print(f"DIFFERS {key}: {before[key]} -> {after[key]}")
        differences += 1
print("identical accuracy" if not differences else f"{differences} accuracy figures differ")
sys.exit(1 if differences else 0)
