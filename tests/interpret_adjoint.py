"""The adjoint kernel under Triton's interpreter (run by ``test_adjoint.py`` with
``TRITON_INTERPRET=1``; also by hand: ``TRITON_INTERPRET=1 python tests/interpret_adjoint.py``).

Every catalog scene (the ``"nearest"`` terms of ``types`` left out: they take the reference)
in float64 with a tenth of the particles inactive and two worlds: the adjoint kernel's gradients
in positions, velocities, float channels, tensor parameters and tables against autograd of the
edge reference; the fallback for a program with a ``"nearest"`` term; a float32 scene's adjoint
and edge reference against the float64 truth (the GPU suite's float32 criterion); a SimModule run
whose backward goes through the adjoint against the same run on edge lists.
"""

from __future__ import annotations

import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from adjoint_check import adjoint_errors, rounding_errors
from rule_catalog import CASES, catalog_scene

import rdpe_torch as rt
from rdpe_torch.pairwise import fused as fused_module

assert os.environ.get("TRITON_INTERPRET") == "1", "run with TRITON_INTERPRET=1"
torch.set_num_threads(1)
TOL = 1e-10
CONFIGS = ((2, True, "clustered"), (3, False, "uniform"), (3, True, "clustered"), (2, False, "uniform"))
REACHED = {"types": ("table 0", "table 1"), "per_world": ("param 0",), "messages": ("heat", "param 0")}
"""Inputs whose gradients must not vanish: tables (per world and not), per-world parameters, a float channel."""
results: dict[str, bool] = {}
start = time.time()
for k, name in enumerate(CASES):
    dim, periodic, layout = CONFIGS[k % len(CONFIGS)]
    sim = catalog_scene(name, dim, periodic, layout, n=30 if dim == 2 else 21, dtype=torch.float64,
                        neighbor_method="fused", seed=k)
    errors = adjoint_errors(sim, seed=k, only_sums=name == "types")
    for key, (error, scale) in errors.items():
        print(f"adjoint {name} {dim}D periodic={periodic} {key}: error {error:.1e} (scale {scale:.1e})")
    ok = all(e < TOL for e, _ in errors.values()) and all(errors[key][1] > 0 for key in ("pos", *REACHED.get(name, ())))
    results[f"adjoint {name}"] = ok
    print(f"adjoint {name}: {'ok' if ok else 'FAIL'} ({time.time() - start:.0f} s)")

# the cell shape of the kernel (one cell's queries per program), each scene in another configuration,
# 2D but for per_world (a 3D program visits three times the cells, and the interpreter's time with them)
launched: set[str] = set()
launch_grid = fused_module.launch_grid


def spied_grid(shape, *args):
    launched.add(shape)
    return launch_grid(shape, *args)


fused_module.launch_grid = spied_grid
for k, name in enumerate(CASES):
    dim, periodic, layout = ((2, False, "uniform"), (2, True, "clustered"))[k % 2]
    if name == "per_world":
        dim, periodic, layout = 3, True, "clustered"
    sim = catalog_scene(name, dim, periodic, layout, n=30 if dim == 2 else 21, dtype=torch.float64,
                        neighbor_method="fused", seed=k)
    sim.backend.shape, sim.backend.block, sim.backend.tile = "cell", 16, 16
    launched.clear()
    errors = adjoint_errors(sim, seed=k, only_sums=name == "types")
    ok = all(e < TOL for e, _ in errors.values()) and all(errors[key][1] > 0 for key in ("pos", *REACHED.get(name, ())))
    ok = ok and launched == {"cell"}  # forward and adjoint launched in the cell shape only
    results[f"adjoint cell {name}"] = ok
    print(f"adjoint cell {name} {dim}D periodic={periodic}: worst {max(e for e, _ in errors.values()):.1e} "
          f"{'ok' if ok else 'FAIL'} ({time.time() - start:.0f} s)")

fused_module.launch_grid = launch_grid

sim = catalog_scene("types", 2, True, "clustered", n=30, dtype=torch.float64, neighbor_method="fused", seed=4)
errors = adjoint_errors(sim, seed=4, expect="reference")
results["nearest falls back"] = all(e == 0 for e, _ in errors.values())
print(f"a nearest term: the reference runs ({time.time() - start:.0f} s)")


def per_world(dtype: torch.dtype) -> rt.Simulation:
    return catalog_scene("per_world", 3, True, "clustered", n=30, dtype=dtype, neighbor_method="fused", seed=5)


rounding = rounding_errors(per_world(torch.float32), per_world(torch.float64), seed=5)
for key, e in rounding.items():
    print(f"float32 rounding per_world {key}: adjoint {e.adjoint:.1e} reference {e.reference:.1e} against float64, "
          f"between {e.between:.1e} (scale {e.scale:.1e}): {'ok' if e.ok() else 'FAIL'}")
results["float32 rounding per_world"] = all(e.ok() for e in rounding.values()) and rounding["param 0"].scale > 0
print(f"float32 against the float64 truth ({time.time() - start:.0f} s)")

calls = []
adjoint_gradients = fused_module.adjoint_gradients


def counted(*args, **kwargs):
    out = adjoint_gradients(*args, **kwargs)
    calls.append(out is not None)
    return out


def module_gradients(method: str) -> dict:
    sim = catalog_scene("per_world", 2, True, "clustered", n=30, dtype=torch.float64, neighbor_method=method)
    module = rt.SimModule(sim, ["Separate.strength", "Cohere.strength", "Collide.restitution"], per_world=True)
    final = module(steps=3)
    ((final.pos ** 2).mean() + (final.vel ** 2).mean()).backward()
    return {k: p.grad.clone() for k, p in module.params.items()}


fused_module.adjoint_gradients = counted
try:
    fused = module_gradients("fused")
finally:
    fused_module.adjoint_gradients = adjoint_gradients
edges = module_gradients("compact")
ok = bool(calls) and all(calls)
for key in edges:
    rel = float(((fused[key] - edges[key]).abs() / edges[key].abs().clamp(min=1e-30)).max())
    print(f"SimModule gradient {key}: fused {fused[key].tolist()} edges {edges[key].tolist()} relative {rel:.1e}")
    ok = ok and rel < TOL and bool(edges[key].abs().min() > 0)
results["module gradients"] = ok
print(f"SimModule through 3 steps, {len(calls)} adjoint backwards: {'ok' if ok else 'FAIL'} "
      f"({time.time() - start:.0f} s)")

if os.environ.get("INTERPRET_RESULTS"):
    with open(os.environ["INTERPRET_RESULTS"], "w") as f:
        json.dump(results, f)
failed = [k for k, v in results.items() if not v]
print("FAILURES:", failed) if failed else print("all checks passed")
sys.exit(1 if failed else 0)
