"""Speed against error: what each knob that trades accuracy for time costs and saves.

Every error is measured against a **converged reference**, so that the step size, the
integrator and the precision all show their cost (no row is "exact" by construction).

* Boids at rdpe's bench_neighbors settings: ``max_neighbors`` (none, 64, 48, 32, 16, 8) x
  strategy (``first`` = rdpe's, ``nearest``), float32 against float64, compiled against eager.
  Reference: float64 with exact neighbor lists (boids are not a converging ODE in dt: their
  rules are per-step, as rdpe's). Errors: neighbor recall (the fraction of the reference's pairs
  the lists keep), acceleration error (relative L2 of one step's velocity change from a common
  state), trajectory error (RMS position difference after a short horizon, over the box size),
  polarization error (late mean polarization against the reference's).
* A Lennard-Jones liquid (rho* 0.75, T* 1.0, shifted-force 2.5 sigma, so that the force is
  continuous and the integrators keep their order), equilibrated with the engine's thermostat,
  then NVE: float64 / float32 x velocity Verlet / semi-implicit Euler x dt 0.001 ... 0.008, and
  neighbor caps. Reference: float64 Verlet at dt / 8 of the smallest dt, exact neighbors.
  Errors: the **trajectory error** (RMS position error in sigma after 0.08 tau, before chaos;
  its slope against dt is the integrator's order, 1 for Euler, 2 for Verlet), the **force
  error** (relative L2 of the conservative acceleration at the same positions: precision and
  neighbor caps, independent of dt), the **energy drift** (least-squares slope of E/N against
  time over a long NVE run, per tau) and the energy **fluctuation** (RMS of E/N about that
  line). Published observables (U/N, pressure, g(r)) are checked by
  :mod:`rdpe_torch.bench.validate`.

Each row's time per step is measured in the same run as its errors. Run:
``python -m rdpe_torch.bench.speed_error [--quick] [--out DIR]``; writes JSON, markdown and a
plot (time per step beside the error: acceleration error for boids, trajectory error for LJ).
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from .. import rules as R
from ..simulation import Simulation
from ..spawn import Box, Crystal, Spawn, crystal_box
from .timing import machine_description, markdown_table, write_report

CAPS = [None, 64, 48, 32, 16, 8]
LJ_DTS = (0.001, 0.002, 0.004, 0.008)
LJ_HORIZON = 0.08
"""Trajectory errors are taken after 0.08 time units (tau), before chaos amplifies them (the
largest Lyapunov exponent of the LJ liquid is a few per tau)."""


DEVICE = "cpu"
"""Where the compared simulations run (``--device``); references are float64 on the same device."""


def _sync() -> None:
    if torch.device(DEVICE).type == "cuda":
        torch.cuda.synchronize()


def boids(n: int, dtype, **kw) -> Simulation:
    rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15, strength=1.0),
             R.Align(radius=0.1, strength=2.0), R.Collide(radius=0.02, restitution=0.8), R.Drag(k=1.0),
             R.SpeedLimit(min=0.2, max=1.5), R.BounceWalls()]
    return Simulation(n, rules, bounds=0.8, spawn=Spawn(Box(), speed=(0.2, 0.6)), dtype=dtype, seed=1, device=DEVICE,
                      **kw)


LJ_DENSITY, LJ_TEMPERATURE, LJ_CUTOFF = 0.75, 1.0, 2.5


def lj_start(cells: int, seed: int = 1, steps: int = 400, cutoff: float = LJ_CUTOFF) -> dict:
    """An equilibrated LJ liquid (rho* 0.75, T* 1.0, shifted-force ``cutoff``, default 2.5 sigma):
    ``4 cells^3`` atoms from an fcc start, melted and thermostatted (Langevin, float64), the
    centre-of-mass velocity removed. Returns ``{"pos", "vel"}`` ``[1, N, 3]`` float64, the box
    ``bounds`` and the ``cutoff``."""
    n, bounds = crystal_box("fcc", cells, LJ_DENSITY)
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=cutoff, mode="force_shift"),
             R.Langevin(temperature=2.0, friction=5.0, name="thermostat"), R.WrapWalls()]
    sim = Simulation(n, rules, bounds=bounds, spawn=Spawn(Crystal("fcc"), temperature=2.0), dt=0.005,
                     integrator="verlet", dtype=torch.float64, seed=seed, device=DEVICE)
    sim.run(steps // 4)
    sim.set_params("thermostat", temperature=LJ_TEMPERATURE)
    sim.run(steps - steps // 4)
    vel = sim.state.vel - sim.state.vel.mean(1, keepdim=True)
    return {"pos": sim.state.pos.clone(), "vel": vel, "bounds": bounds, "cutoff": cutoff}


def lj_liquid(start: dict, dtype, dt: float = 0.004, integrator: str = "verlet", **kw) -> Simulation:
    """NVE LJ liquid from ``start`` (:func:`lj_start`) in ``dtype`` with ``dt`` and ``integrator``."""
    pos, vel = start["pos"], start["vel"]
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=start["cutoff"], mode="force_shift"), R.WrapWalls()]
    return Simulation(pos.shape[1], rules, bounds=start["bounds"], dt=dt, integrator=integrator, dtype=dtype,
                      spawn=lambda ctx: {"pos": pos.to(ctx.scene.dtype), "vel": vel.to(ctx.scene.dtype)},
                      device=DEVICE, **kw)


def position_error(sim: Simulation, ref: Simulation) -> float:
    """RMS minimum-image distance between the two simulations' positions (scene units)."""
    box = torch.tensor(ref.scene.lengths, dtype=torch.float64, device=ref.device)
    d = sim.state.pos.double() - ref.state.pos
    d = d - box * torch.round(d / box)
    return float(d.square().sum(-1).mean().sqrt())


def lj_trajectory_error(make, ref: Simulation, horizon: float) -> float:
    """RMS position error after ``horizon`` time units of ``make()`` against the converged ``ref``
    (already advanced to the horizon) from the same start."""
    sim = make()
    sim.run(round(horizon / sim.dt))
    return position_error(sim, ref)


def force_error(sim: Simulation, ref: Simulation) -> float:
    """Relative L2 error of the conservative acceleration at the reference's state (the precision
    and neighbor-list error of the force itself, independent of dt)."""
    state = ref.state
    a_ref = ref.program.conservative_acceleration(state, ref.inputs, [])
    ours = state.to(dtype=sim.scene.dtype)
    a = sim.program.conservative_acceleration(ours, sim.inputs, []).double()
    return float((a - a_ref).norm() / a_ref.norm().clamp(min=1e-300))


def energy_drift(make, duration: float, samples: int = 100) -> tuple[float, float]:
    """``(slope, fluctuation)``: the least-squares slope of the total energy per particle against
    time over an NVE run of ``duration`` time units, and the RMS deviation of E/N from that line."""
    sim = make()
    steps = max(round(duration / sim.dt), 1)
    every = max(steps // samples, 1)
    n = sim.num_particles
    times, energies = [0.0], [float(sim.energy()["total"].double().sum()) / n]
    for k in range(1, steps // every + 1):
        sim.run(every)
        times.append(k * every * sim.dt)
        energies.append(float(sim.energy()["total"].double().sum()) / n)
    t = torch.tensor(times, dtype=torch.float64)
    e = torch.tensor(energies, dtype=torch.float64)
    if not bool(torch.isfinite(e).all()):
        return math.inf, math.inf
    tc = t - t.mean()
    slope = float((tc * (e - e.mean())).sum() / (tc * tc).sum())
    return slope, float((e - e.mean() - slope * tc).square().mean().sqrt())


def convergence_order(dts, errors) -> float:
    """The least-squares slope of log(error) against log(dt)."""
    x = torch.log(torch.tensor(dts, dtype=torch.float64))
    y = torch.log(torch.tensor(errors, dtype=torch.float64))
    xc = x - x.mean()
    return float((xc * (y - y.mean())).sum() / (xc * xc).sum())


def trajectory_errors(start: dict, dts, integrator: str, horizon: float, ref_dt: float,
                      dtype=torch.float64) -> list[float]:
    """Trajectory errors at ``horizon`` for each dt against float64 Verlet at ``ref_dt``."""
    ref = lj_liquid(start, torch.float64, dt=ref_dt, integrator="verlet")
    ref.run(round(horizon / ref_dt))
    return [lj_trajectory_error(lambda: lj_liquid(start, dtype, dt=dt, integrator=integrator), ref, horizon)
            for dt in dts]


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
    """Median ms per checked step (after one warm-up step; the device synchronized)."""
    sim.step()
    sim.step()
    _sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.step()
        _sync()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2] * 1e3


def recall(sim: Simulation, ref: Simulation, radius: float) -> float:
    """Fraction of the reference's pairs within ``radius`` that ``sim``'s lists keep (same state)."""
    state = ref.state.to(dtype=sim.scene.dtype)
    ours = sim.search(state.pos, state.alive)
    exact = ref.search(ref.state.pos, ref.state.alive)

    def pairs(nbrs, pos):
        rows = torch.arange(nbrs.index.shape[0], device=nbrs.index.device)[:, None].expand_as(nbrs.index)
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


def run(quick: bool = False, n_boids: int | None = None, n_cells: int | None = None):
    n_boids = n_boids or (1000 if quick else 5000)
    n_cells = n_cells or (3 if quick else 5)
    horizon, long_run, repeats = (20, 100, 15) if quick else (50, 400, 21)
    drift_time = 1.0 if quick else 4.0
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
            state, _ = step(state)
            _sync()
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                state, _ = step(state)
                _sync()
                times.append(time.perf_counter() - t0)
            rows.append({"scene": "boids", "config": "float32 compiled (padded)", "ms_per_step": sorted(times)[len(times) // 2] * 1e3,
                         "recall": 1.0, "accel_error": rows[1]["accel_error"], "trajectory_error": rows[1]["trajectory_error"],
                         "polarization_error": rows[1]["polarization_error"]})
            print(f"boids compiled: {rows[-1]['ms_per_step']:.1f} ms", flush=True)
        except Exception as err:  # compilation needs a C++ compiler
            print(f"boids compiled: skipped ({type(err).__name__}: {err})", flush=True)

    # --- Lennard-Jones liquid against a converged reference: dtype, dt, integrator, neighbor cap
    start = lj_start(n_cells)
    n_lj = start["pos"].shape[1]
    ref_dt = LJ_DTS[0] / 8
    ref = lj_liquid(start, torch.float64, dt=ref_dt, integrator="verlet")
    ref.run(round(LJ_HORIZON / ref_dt))
    ref0 = lj_liquid(start, torch.float64, dt=ref_dt, integrator="verlet")
    configs = [(dtype, integrator, dt, None) for dtype in (torch.float64, torch.float32)
               for integrator in ("verlet", "euler") for dt in LJ_DTS]
    if not quick:
        configs += [(torch.float32, "verlet", 0.004, (cap, "nearest")) for cap in (48, 32)]
    for dtype, integrator, dt, cap in configs:
        kw = {} if cap is None else {"max_neighbors": cap[0], "neighbor_strategy": cap[1]}
        make = lambda: lj_liquid(start, dtype, dt=dt, integrator=integrator, **kw)  # noqa: E731
        ms = time_step(make(), repeats)
        traj = lj_trajectory_error(make, ref, LJ_HORIZON)
        force = force_error(make(), ref0)
        slope, fluct = energy_drift(make, drift_time)
        label = f"{str(dtype).split('.')[-1]} {integrator} dt={dt}" + ("" if cap is None else f" cap {cap[0]} {cap[1]}")
        rows.append({"scene": "lennard_jones", "config": label, "ms_per_step": ms, "recall": 1.0, "dt": dt,
                     "integrator": integrator, "dtype": str(dtype).split(".")[-1],
                     "trajectory_error": traj, "force_error": force, "energy_drift_per_particle_per_tau": slope,
                     "energy_fluctuation_per_particle": fluct})
        print(f"LJ {label}: {ms:.1f} ms, traj {traj:.2e}, force {force:.1e}, drift {slope:+.1e}/tau, "
              f"fluct {fluct:.1e}", flush=True)
    for dtype in ("float64", "float32"):
        for integrator in ("verlet", "euler"):
            picked = [r for r in rows if r["scene"] == "lennard_jones" and r["dtype"] == dtype
                      and r["integrator"] == integrator and "cap" not in r["config"]]
            order = convergence_order([r["dt"] for r in picked], [r["trajectory_error"] for r in picked])
            for r in picked:
                r["trajectory_order"] = order
            print(f"LJ {dtype} {integrator}: trajectory error ~ dt^{order:.2f}", flush=True)
    return rows, n_boids, n_lj


def _markdown(machine, rows, n_boids, n_lj) -> str:
    boids_rows = [r for r in rows if r["scene"] == "boids"]
    lj_rows = [r for r in rows if r["scene"] == "lennard_jones"]
    out = (f"Boids: {n_boids} particles at rdpe's bench_neighbors settings, against float64 with exact neighbors. "
           f"Lennard-Jones: {n_lj} atoms, rho* 0.75, T* 1.0, shifted-force cutoff 2.5 sigma, NVE from an equilibrated "
           f"state, against float64 Verlet at dt = {LJ_DTS[0] / 8} with exact neighbors (trajectory error: RMS position "
           f"error in sigma after {LJ_HORIZON} tau). {machine.get('gpu', machine['cpu'])}, torch threads "
           f"{machine['torch_threads']}, torch {machine['torch']}.\n\n")
    header = ["configuration", "ms/step", "neighbor recall", "accel. error", "trajectory error", "polarization error"]
    table = [[r["config"], f"{r['ms_per_step']:.1f}", f"{r['recall']:.3f}", f"{r['accel_error']:.1e}",
              f"{r['trajectory_error']:.1e}", f"{r['polarization_error']:.3f}"] for r in boids_rows]
    out += markdown_table(header, table) + "\n"
    header = ["configuration", "ms/step", "trajectory error (σ)", "order", "force error", "drift of E/N per τ",
              "fluctuation of E/N"]
    table = [[r["config"], f"{r['ms_per_step']:.1f}", f"{r['trajectory_error']:.1e}",
              f"{r['trajectory_order']:.2f}" if "trajectory_order" in r else "–", f"{r['force_error']:.1e}",
              f"{r['energy_drift_per_particle_per_tau']:+.1e}", f"{r['energy_fluctuation_per_particle']:.1e}"]
             for r in lj_rows]
    return out + markdown_table(header, table)


def _error_of(row) -> float:
    return row["trajectory_error"] if row["scene"] == "lennard_jones" else row["accel_error"]


def _plot(rows, path) -> None:
    """One row of panels per scene: configurations down the side (sorted by error), their error
    (log scale; acceleration error for boids, trajectory error for LJ) and their time per step."""
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        print("plot: matplotlib is not installed (pip install 'rdpe-torch[bench]')")
        return
    scenes = [s for s in ("boids", "lennard_jones") if any(r["scene"] == s for r in rows)]
    groups = [sorted((r for r in rows if r["scene"] == s), key=lambda r: -_error_of(r)) for s in scenes]
    nonzero = [_error_of(r) for r in rows if 0 < _error_of(r) < math.inf]
    exact_at = (min(nonzero) if nonzero else 1e-6) / 30  # where an error of exactly 0 is drawn
    fig, axes = plt.subplots(len(scenes), 2, squeeze=False,
                             figsize=(10, 1.2 + 0.3 * sum(len(g) for g in groups)),
                             gridspec_kw={"height_ratios": [len(g) for g in groups], "width_ratios": (3, 2)})
    for (err_ax, ms_ax), scene, group in zip(axes, scenes, groups):
        y = list(range(len(group)))
        errors = [_error_of(r) for r in group]
        drawn = [e if 0 < e < math.inf else exact_at for e in errors]
        err_ax.scatter(drawn, y, s=28, c=["tab:green" if e == 0 else "tab:blue" for e in errors], zorder=3)
        for yi, e in zip(y, errors):
            if e == 0:
                err_ax.annotate("same as reference", (exact_at, yi), xytext=(6, -3), textcoords="offset points",
                                fontsize=8)
        err_ax.set_xscale("log")
        err_ax.set_yticks(y, [r["config"] for r in group], fontsize=8)
        err_ax.grid(axis="x", alpha=0.3)
        err_ax.set_ylabel(scene.replace("_", "-"))
        err_ax.set_xlabel("relative acceleration error vs float64 exact" if scene == "boids" else
                          f"RMS position error (σ) after {LJ_HORIZON} τ vs converged float64 Verlet")
        ms_ax.barh(y, [r["ms_per_step"] for r in group], color="tab:gray")
        for yi, r in zip(y, group):
            ms_ax.annotate(f"{r['ms_per_step']:.1f}", (r["ms_per_step"], yi), xytext=(3, -3), textcoords="offset points",
                           fontsize=7)
        ms_ax.set_yticks(y, [""] * len(y))
        ms_ax.grid(axis="x", alpha=0.3)
        ms_ax.set_xlabel("ms per step")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--device", default="cpu", help="where the simulations run (e.g. cuda: the fused kernel)")
    parser.add_argument("--boids", type=int, default=None, help="boids particles (default 5000; 1000 with --quick)")
    parser.add_argument("--cells", type=int, default=None,
                        help="fcc cells per axis of the LJ liquid, 4 cells^3 atoms (default 5; 3 with --quick)")
    args = parser.parse_args(argv)
    global DEVICE
    DEVICE = args.device
    rows, n_boids, n_lj = run(args.quick, args.boids, args.cells)
    machine = machine_description(args.device)
    md = _markdown(machine, rows, n_boids, n_lj)
    path = write_report(args.out, "speed_error", machine, rows, md)
    _plot(rows, str(path.with_suffix(".png")))
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
