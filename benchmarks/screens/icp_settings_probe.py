"""How the ICP schedule was chosen (issue 7): near misses made from the ground truth.

Every 6th 3DMatch pair of each development scene with j - i > 1 (47 pairs) gets its GT turned by
2-15 degrees about the centre of the aligned source and shifted by up to 0.2 m (seeded), the
kind of error a RANSAC fit on a few dozen inliers makes. Each schedule refines them; printed:
RR before and after, pairs broken / fixed, median rotation error, time per pair.

    python benchmarks/screens/icp_settings_probe.py [DATA]
"""
import numpy as np, time, sys
from yoho.datasets import load_benchmark
from yoho.icp import prepare_icp_cloud, refine_icp
import yoho.icp as I
from yoho.geometry import transform_errors, make_transform, apply_transform
from yoho.metrics import transformation_rmse_sq
from scipy.spatial.transform import Rotation
b = load_benchmark(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/3dmatch_test_predator", "3DMatch")
rng = np.random.default_rng(0)
prep={}; cases=[]
for sc in b.scenes:
  for pair in sc.pairs[::6][:25]:
    if pair.j-pair.i<=1: continue
    T_gt, info = b.pair_ground_truth(pair)
    for k in (pair.i, pair.j):
        if (sc.name,k) not in prep: prep[(sc.name,k)]=(b.load_fragment(sc,k))
    src = prep[(sc.name,pair.j)]
    c = apply_transform(T_gt, src).mean(0)
    ax = rng.normal(size=3); ax/=np.linalg.norm(ax)
    ang = rng.uniform(2, 15)
    R = Rotation.from_rotvec(np.deg2rad(ang)*ax).as_matrix()
    t = rng.normal(size=3); t = t/np.linalg.norm(t)*rng.uniform(0,0.2)
    D = make_transform(R, c - R@c + t)
    cases.append((sc.name,pair,T_gt,info,D@T_gt, ang))
icp = {}
def run(label, iters):
    t=[]; ok0=[]; ok1=[]; e=[]
    for name,pair,T_gt,info,T0,ang in cases:
        for k in (pair.i,pair.j):
            if (name,k) not in icp: icp[(name,k)] = prepare_icp_cloud(prep[(name,k)],0.025)
        t0=time.perf_counter(); r = refine_icp(icp[(name,pair.j)], icp[(name,pair.i)], T0, iterations_per_level=iters); t.append(time.perf_counter()-t0)
        ok0.append(transformation_rmse_sq(T0,T_gt,info)<=0.04); ok1.append(transformation_rmse_sq(r.T_target_source,T_gt,info)<=0.04)
        e.append(transform_errors(r.T_target_source,T_gt)[0])
    ok0=np.array(ok0); ok1=np.array(ok1)
    print(label, f"n={len(cases)} RR before {ok0.mean():.3f} after {ok1.mean():.3f} broke {np.sum(ok0&~ok1)} fixed {np.sum(~ok0&ok1)} medRRE {np.median(e):.2f} t {np.mean(t):.3f}")
SCHEDULES = [("2 levels: 6v->2v on 2v, 2v->1v on v", ((2.0, 6.0, 2.0), (1.0, 2.0, 1.0)), 12),
             ("2 levels: 8v->2v, 2v->1v", ((2.0, 8.0, 2.0), (1.0, 2.0, 1.0)), 12),
             ("3 levels: 12v->4v on 4v, 4v->2v on 2v, 2v->1v (taken)", ((4.0, 12.0, 4.0), (2.0, 4.0, 2.0), (1.0, 2.0, 1.0)), 12),
             ("2 levels 6v, 25 iterations per level", ((2.0, 6.0, 2.0), (1.0, 2.0, 1.0)), 25)]
for label, levels, iters in SCHEDULES:
    I.LEVELS = levels
    icp.clear()
    run(label, iters)
