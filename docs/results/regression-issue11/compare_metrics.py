"""compare_metrics.py BEFORE.json AFTER.json: accuracy keys equal (rel 1e-6), timing keys reported."""
import json, math, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
norm = lambda k: k.replace("centre", "center")
a = {norm(k): v for k, v in a.items()}; b = {norm(k): v for k, v in b.items()}
timing = lambda k: any(t in k for t in ("_ms", "ms_", "time", "seconds", "_s_", "cycle_s", "fps", "hz"))
bad = 0
for k in sorted(set(a) | set(b)):
    va, vb = a.get(k), b.get(k)
    if k not in a or k not in b:
        print(f"KEY ONLY IN {'after' if k in b else 'before'}: {k}"); bad += 1; continue
    same = va == vb or (isinstance(va, float) and isinstance(vb, float) and (math.isclose(va, vb, rel_tol=1e-6, abs_tol=1e-9) or (math.isnan(va) and math.isnan(vb))))
    if timing(k):
        print(f"timing {k}: {va} -> {vb}")
    elif not same:
        print(f"DIFF {k}: {va} -> {vb}"); bad += 1
print("RESULT:", "identical accuracy" if not bad else f"{bad} accuracy differences")
