"""Check both fused Triton kernels on the CPU with Triton's interpreter (no GPU needed).

The lists of the neighbor kernel must equal the torch padded method's, and the rule sums of the
sums kernel must match their torch twin (float32 rounding), on 2D/3D open/periodic scenes.

Run (in an environment that has Triton; about 1.5 minutes):
    TRITON_INTERPRET=1 python benchmarks/triton_interpret_check.py
"""

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.spatial import triton_neighbors as TN
from rdpe_torch.spatial.triton_sums import neighbor_sums
from rdpe_torch.spatial.sums_reference import neighbor_sums_reference
from rdpe_torch.spatial.neighbors import find_neighbors
worst = 0.0
for dim in (2, 3):
    for wrap in (False, True):
        rules = [R.Separate(radius=0.05), R.Cohere(radius=0.15), R.Align(radius=0.1), R.Collide(radius=0.03), R.WrapWalls() if wrap else R.BounceWalls()]
        sim = rt.Simulation(300, rules, num_worlds=2, dim=dim, bounds=0.3, seed=3, spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)))
        st = sim.state
        sim.search(st.pos, st.alive)
        table = sim.search.hash.build(st.pos, st.alive)
        cap = sim.search.capacity
        ref = find_neighbors(table, st.pos, sim.search.radius, cap, method="padded")
        index, mask, found = TN.neighbors_triton(table, st.pos, sim.search.radius, cap.neighbors, None)
        same = torch.equal(index[mask], ref.index.reshape(-1, cap.neighbors)[ref.mask.reshape(-1, cap.neighbors)]) and torch.equal(mask, ref.mask.reshape(-1, cap.neighbors))
        sim.fused_reference = True
        terms = sim._fused_terms()
        radii = {k: torch.tensor(float(r)) for k, r in terms.items()}
        kern = neighbor_sums(table, st.pos, st.vel, radii)
        twin = neighbor_sums_reference(sim.geometry(st), st.vel, terms)
        d = max(float((x - y).abs().max()) for k in terms for x, y in zip(*[v if isinstance(v, tuple) else (v,) for v in (kern[k], twin[k])]))
        worst = max(worst, d)
        print(f"{dim}D periodic={wrap}: lists identical {same}, sums max |diff| {d:.2e}")
        assert same
print("worst sums difference", worst)
assert worst < 1e-5, worst
