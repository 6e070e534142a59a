"""Feature time per fragment at 5000 keypoints: old (density) against new (normal channels) weights, alternating on the same 6 kitchen fragments, one process.

    python benchmarks/feature_time.py
"""
import time, numpy as np
from yoho.pipeline import YohoExtractor
from yoho.nn import YohoNetworks
from yoho.datasets import load_benchmark
b = load_benchmark("../shared/data/3dmatch_test_predator", "3DMatch"); sc = b.scenes[0]
frags = [b.load_fragment(sc, k) for k in range(6)]
ex = {n: YohoExtractor(YohoNetworks.load(w)) for n, w in [("old", "benchmarks/weights/density/yoho_pn_val_mit_lab.npz"), ("new", "src/yoho/weights/yoho_pn.npz")]}
for e in ex.values(): e.extract(frags[0])
t = {n: [] for n in ex}
for f in frags:
    for n, e in ex.items():
        t0 = time.perf_counter(); out = e.extract(f); t[n].append((time.perf_counter() - t0, *out["timing"], len(out["keypoints"])))
for n, v in t.items():
    v = np.array(v); print(n, "median total %.2f s" % np.median(v[:,0]), "patches/binning+backbone/embedder", np.round(np.median(v[:,1:4],0),2), "keypoints", int(np.median(v[:,4])))
