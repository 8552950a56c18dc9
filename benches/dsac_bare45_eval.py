"""Scores the bare runs resumed by `benches/resume_snapshots.sh` (python benches/dsac_bare45_eval.py): every snapshot (the first 20 minutes' and the resumed ones) bare on
the four-cell validation, the best of the first 20 minutes and the best overall on the test seeds."""
import csv, json, os, sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
os.chdir(REPO)  # the snapshots' paths are relative to the repository
sys.path.insert(0, str(REPO / "benches"))
import huauv
from sb3_vs_dsac import mean_sigma

CELLS = [(s, d) for s in ("env1", "env2") for d in ("air", "water")]
val = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=20, horizon=5000, seed=1_000_000, force=True,
           progress=False, threads=2)
test = dict(scenes=["env1", "env2"], domains=["air", "water"], trials=40, horizon=5000, seed=0, force=True,
            progress=False, threads=2)
out = REPO / "runs" / "h128_bare45"
b = huauv.evaluate(huauv.policy("bug2"), out=out / "eval" / "bug2_val", **val)
bug2_val = {c: mean_sigma(b, *c) for c in CELLS}
bt = huauv.evaluate(huauv.policy("bug2"), out=out / "eval" / "bug2_test", **test)
rows, picks = [], []
for seed in (0, 1):
    first = json.loads(REPO / "runs" / "h128_guard" / f"seed_{seed}" / "fixed-h128-both" / "snapshots.json".read_text())
    snaps = [dict(path=s["path"], minutes=s["minutes"], updates=s["updates"]) for s in first]
    for k, snap in enumerate(sorted((out / f"seed_{seed}").glob("snap_*")), 1):
        st = json.loads((snap / "state.json").read_text()) if (snap / "state.json").exists() else {}
        snaps.append(dict(path=str(snap), minutes=20 + 2.5 * k, updates=st.get("progress", {}).get("updates")))
    for k, s in enumerate(snaps):
        r = huauv.evaluate(huauv.policy("dsac:" + s["path"]), out=out / "eval" / f"val_s{seed}_{k}", **val)
        s["val_ratio"] = round(sum(mean_sigma(r, *c) / bug2_val[c] for c in CELLS) / 4, 4)
        s["val_collisions"] = sum(t["collided"] for t in r["trials"])
        s["seed"] = seed
        print(seed, round(s["minutes"], 1), s["updates"], s["val_ratio"], s["val_collisions"], flush=True)
        rows.append(s)
    for label, pool in (("first 20 min", [s for s in snaps if s["minutes"] <= 20.5]), ("all 45 min", snaps)):
        best = min(pool, key=lambda s: s["val_ratio"])
        r = huauv.evaluate(huauv.policy("dsac:" + best["path"]), out=out / "eval" / f"test_s{seed}_{label[:3]}", **test)
        cells = {(c["scene"], c["domain"]): c for c in r["cells"]}
        ratios = [round(cells[c]["mean_sigma"] / mean_sigma(bt, *c), 2) for c in CELLS]
        coll = sum(c["collisions"] for c in r["cells"])
        picks.append(dict(seed=seed, pool=label, minutes=round(best["minutes"], 1), updates=best["updates"],
                          val_ratio=best["val_ratio"], env1_air=ratios[0], env1_water=ratios[1], env2_air=ratios[2],
                          env2_water=ratios[3], collisions=coll, trials=160))
        print(picks[-1], flush=True)
for name, data in (("curves.csv", rows), ("selected.csv", picks)):
    with open(out / name, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in data for k in r)))
        w.writeheader(); w.writerows(data)
