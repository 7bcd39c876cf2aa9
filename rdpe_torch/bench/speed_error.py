"""Speed against error: what each knob that trades accuracy for time costs and saves.

Scenes: boids at rdpe's bench_neighbors settings and a Lennard-Jones gas. Knobs:
``max_neighbors`` (none, 64, 48, 32, 16, 8) x strategy (``first`` = rdpe's, ``nearest``),
float32 against float64, the step size and the integrator (semi-implicit Euler, velocity
Verlet), and compiled against eager. The reference is the exact float64 scene (exact neighbor
lists, themselves tested against brute force). Errors:

* neighbor recall: the fraction of the reference's within-radius pairs that the lists keep;
* acceleration error: relative L2 of one step's velocity change from a common state;
* trajectory error: RMS position difference after a short horizon, over the box size;
* energy drift (LJ): the largest ``|E(t) - E(0)|`` per particle over the run;
* polarization error (boids): ``|mean polarization - reference's|`` over the last part of a longer run.

Run: ``python -m rdpe_torch.bench.speed_error [--quick] [--out DIR]``; writes JSON, markdown
and a Pareto plot (time per step against acceleration error).
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from .. import rules as R
from ..simulation import Simulation
from ..spawn import Box, Lattice, Spawn
from .timing import machine_description, markdown_table, write_report

CAPS = [None, 64, 48, 32, 16, 8]


def boids(n: int, dtype, **kw) -> Simulation:
    rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15, strength=1.0),
             R.Align(radius=0.1, strength=2.0), R.Collide(radius=0.02, restitution=0.8), R.Drag(k=1.0),
             R.SpeedLimit(min=0.2, max=1.5), R.BounceWalls()]
    return Simulation(n, rules, bounds=0.8, spawn=Spawn(Box(), speed=(0.2, 0.6)), dtype=dtype, seed=1, **kw)


def lj_gas(n: int, dtype, dt: float = 0.004, integrator: str = "verlet", **kw) -> Simulation:
    side = (n / 0.3) ** (1 / 3)  # density 0.3 sigma^-3
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5, smooth=True), R.WrapWalls()]
    return Simulation(n, rules, bounds=(0.0, side), spawn=Spawn(Lattice(jitter=0.1), speed=(0.5, 1.0)),
                      dt=dt, integrator=integrator, dtype=dtype, seed=1, **kw)


def polarization(sim: Simulation) -> float:
    v = sim.state.vel.double()
    return float((v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)).mean(1).norm(dim=-1).mean())


def late_polarization(sim: Simulation, steps: int) -> float:
    """Mean polarization over the ``steps // 4`` steps that follow ``steps`` steps."""
    sim.run(steps)
    values = []
    for _ in range(max(steps // 4, 1)):
        sim.step()
        values.append(polarization(sim))
    return sum(values) / len(values)


def time_step(sim: Simulation, repeats: int) -> float:
    sim.step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.step()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2] * 1e3


def recall(sim: Simulation, ref: Simulation, radius: float) -> float:
    """Fraction of the reference's pairs within ``radius`` that ``sim``'s lists keep (same state)."""
    state = ref.state.to(dtype=sim.scene.dtype)
    ours = sim.search(state.pos, state.alive)
    exact = ref.search(ref.state.pos, ref.state.alive)

    def pairs(nbrs, pos):
        rows = torch.arange(nbrs.index.shape[0])[:, None].expand_as(nbrs.index)
        flat = pos.reshape(-1, pos.shape[-1]).double()
        d = (flat[nbrs.index] - flat[rows]).norm(dim=-1)
        keep = nbrs.mask & (d < radius)
        return set(zip(rows[keep].tolist(), nbrs.index[keep].tolist()))

    want = pairs(exact, ref.state.pos)
    got = pairs(ours, ref.state.pos)
    return len(want & got) / max(len(want), 1)


def acceleration_error(make, ref_make) -> float:
    sim, ref = make(), ref_make()
    start = ref.state
    sim.set_state(start.to(dtype=sim.scene.dtype))
    a = (sim.advance(sim.state).vel.double() - start.vel) / sim.dt
    b = (ref.advance(start).vel - start.vel) / ref.dt
    return float((a - b).norm() / b.norm().clamp(min=1e-300))


def trajectory_error(make, ref_make, horizon: int, extent: float) -> float:
    sim, ref = make(), ref_make()
    sim.set_state(ref.state.to(dtype=sim.scene.dtype))
    steps = round(horizon * ref.dt / sim.dt)
    sim.run(steps)
    ref.run(horizon)
    return float((sim.state.pos.double() - ref.state.pos).square().mean().sqrt() / extent)


def run(quick: bool = False):
    n_boids, n_lj = (1000, 216) if quick else (5000, 512)
    horizon, long_run, repeats = (20, 100, 3) if quick else (50, 400, 5)
    rows = []

    # --- boids: caps x strategies, float32 vs float64, compiled
    ref_make = lambda: boids(n_boids, torch.float64)  # noqa: E731
    pol_ref = late_polarization(ref_make(), long_run)
    configs = [("float64", None, "nearest", torch.float64), ("float32", None, "nearest", torch.float32)]
    configs += [(f"cap {k} {s}", k, s, torch.float32) for k in CAPS if k for s in ("first", "nearest")]
    base = ref_make()
    for label, cap, strategy, dtype in configs:
        make = lambda: boids(n_boids, dtype, max_neighbors=cap, neighbor_strategy=strategy)  # noqa: E731
        sim = make()
        ms = time_step(sim, repeats)
        rec = recall(make(), base, 0.15)
        acc = acceleration_error(make, ref_make)
        traj = trajectory_error(make, ref_make, horizon, 1.6)
        pol_err = abs(late_polarization(make(), long_run) - pol_ref)
        rows.append({"scene": "boids", "config": label, "ms_per_step": ms, "recall": rec, "accel_error": acc,
                     "trajectory_error": traj, "polarization_error": pol_err})
        print(f"boids {label}: {ms:.1f} ms, recall {rec:.3f}, accel {acc:.2e}, traj {traj:.2e}, pol {pol_err:.3f}", flush=True)
    if not quick:
        try:
            sim = boids(n_boids, torch.float32)
            step = torch.compile(sim.step_function(), fullgraph=True, dynamic=False)
            state, _ = step(sim.state)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                state, _ = step(state)
                times.append(time.perf_counter() - t0)
            rows.append({"scene": "boids", "config": "float32 compiled (padded)", "ms_per_step": sorted(times)[len(times) // 2] * 1e3,
                         "recall": 1.0, "accel_error": rows[1]["accel_error"], "trajectory_error": rows[1]["trajectory_error"],
                         "polarization_error": rows[1]["polarization_error"]})
            print(f"boids compiled: {rows[-1]['ms_per_step']:.1f} ms", flush=True)
        except Exception as err:  # compilation needs a C++ compiler
            print(f"boids compiled: skipped ({type(err).__name__}: {err})", flush=True)

    # --- Lennard-Jones: dtype, dt, integrator
    lj_ref = lambda: lj_gas(n_lj, torch.float64, dt=0.001, integrator="verlet")  # noqa: E731
    for dtype in (torch.float64, torch.float32):
        for integrator in ("verlet", "euler"):
            for dt in (0.001, 0.004, 0.008):
                make = lambda: lj_gas(n_lj, dtype, dt=dt, integrator=integrator)  # noqa: E731
                sim = make()
                ms = time_step(sim, repeats)
                acc = acceleration_error(make, lambda: lj_gas(n_lj, torch.float64, dt=dt, integrator=integrator))
                traj = trajectory_error(make, lj_ref, horizon * 4, sim.scene.lengths[0])
                sim = make()
                e0 = float(sim.energy()["total"])
                worst = 0.0
                steps = round(long_run * 4 * 0.004 / dt)
                for k in range(steps):
                    sim.step()
                    if k % max(steps // 20, 1) == 0:
                        worst = max(worst, abs(float(sim.energy()["total"]) - e0))
                label = f"{str(dtype).split('.')[-1]} {integrator} dt={dt}"
                rows.append({"scene": "lennard_jones", "config": label, "ms_per_step": ms, "recall": 1.0,
                             "accel_error": acc, "trajectory_error": traj, "energy_drift_per_particle": worst / n_lj})
                print(f"LJ {label}: {ms:.1f} ms, accel {acc:.2e}, traj {traj:.2e}, energy {worst / n_lj:.2e}", flush=True)
    return rows, n_boids, n_lj


def _markdown(machine, rows, n_boids, n_lj) -> str:
    header = ["scene", "configuration", "ms/step", "neighbor recall", "accel. error", "trajectory error",
              "energy drift / particle", "polarization error"]
    table = [[r["scene"], r["config"], f"{r['ms_per_step']:.1f}", f"{r['recall']:.3f}", f"{r['accel_error']:.1e}",
              f"{r['trajectory_error']:.1e}", f"{r['energy_drift_per_particle']:.1e}" if "energy_drift_per_particle" in r else "–",
              f"{r['polarization_error']:.3f}" if "polarization_error" in r else "–"] for r in rows]
    note = (f"Boids: {n_boids} particles at rdpe's bench_neighbors settings; Lennard-Jones: {n_lj} particles, "
            f"density 0.3, shifted-force cutoff 2.5 sigma. Reference: float64, exact neighbors (LJ: Verlet, dt = 0.001; "
            f"acceleration errors against float64 at the same dt and integrator). {machine['cpu']}, "
            f"torch threads {machine['torch_threads']}, torch {machine['torch']}.\n\n")
    return note + markdown_table(header, table)


def _plot(rows, path) -> None:
    """One row of panels per scene: configurations down the side (sorted by error), their error
    (log scale; exact results marked "exact" at the left edge) and their time per step."""
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        print("plot: matplotlib is not installed (pip install 'rdpe-torch[bench]')")
        return
    scenes = [s for s in ("boids", "lennard_jones") if any(r["scene"] == s for r in rows)]
    groups = [sorted((r for r in rows if r["scene"] == s), key=lambda r: -r["accel_error"]) for s in scenes]
    nonzero = [r["accel_error"] for r in rows if r["accel_error"] > 0]
    exact_at = (min(nonzero) if nonzero else 1e-6) / 30  # where an error of exactly 0 is drawn
    fig, axes = plt.subplots(len(scenes), 2, squeeze=False, sharex="col",
                             figsize=(10, 1.2 + 0.3 * sum(len(g) for g in groups)),
                             gridspec_kw={"height_ratios": [len(g) for g in groups], "width_ratios": (3, 2)})
    for (err_ax, ms_ax), scene, group in zip(axes, scenes, groups):
        y = list(range(len(group)))
        errors = [r["accel_error"] for r in group]
        drawn = [e if e > 0 else exact_at for e in errors]
        err_ax.scatter(drawn, y, s=28, c=["tab:green" if e == 0 else "tab:blue" for e in errors], zorder=3)
        for yi, e in zip(y, errors):
            if e == 0:
                err_ax.annotate("exact", (exact_at, yi), xytext=(6, -3), textcoords="offset points", fontsize=8)
        err_ax.set_xscale("log")
        err_ax.set_yticks(y, [r["config"] for r in group], fontsize=8)
        err_ax.grid(axis="x", alpha=0.3)
        err_ax.set_ylabel(scene.replace("_", "-"))
        ms_ax.barh(y, [r["ms_per_step"] for r in group], color="tab:gray")
        for yi, r in zip(y, group):
            ms_ax.annotate(f"{r['ms_per_step']:.1f}", (r["ms_per_step"], yi), xytext=(3, -3), textcoords="offset points",
                           fontsize=7)
        ms_ax.set_yticks(y, [""] * len(y))
        ms_ax.grid(axis="x", alpha=0.3)
    axes[-1][0].set_xlabel("relative acceleration error against the float64 exact reference")
    axes[-1][1].set_xlabel("ms per step")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    rows, n_boids, n_lj = run(args.quick)
    machine = machine_description("cpu")
    md = _markdown(machine, rows, n_boids, n_lj)
    path = write_report(args.out, "speed_error", machine, rows, md)
    _plot(rows, str(path.with_suffix(".png")))
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
