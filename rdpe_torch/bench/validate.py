"""Validation against published Lennard-Jones data, with the engine's own starts, thermostat and observables.

Three state points, three cutoff conventions (reduced units, sigma = epsilon = m = 1):

1. NIST SRSW Monte Carlo (NVT, N = 500): LJ truncated at 3 sigma with the standard long-range
   corrections, T* = 0.85, rho* = 0.776: U/N = -5.5121 +- 0.00046, p = 0.0068 +- 0.0018.
   The engine runs ``LennardJones(mode="none")`` (truncated, not shifted), so
   ``U = U_engine + N * U_tail`` and ``p = p_virial + p_tail`` (:func:`~rdpe_torch.observables.lj_tail`).
2. Thol et al., Int. J. Thermophys. 36, 25 (2015), the cut-and-shifted 2.5 sigma EOS (what plain
   ``LennardJones(cutoff=2.5)``, ``mode="shift"``, is): T* = 1.0, rho* = 0.75: U/N = -4.4287, p = 0.9897 (an EOS
   fit: no error bar given; its uncertainty is taken as 0 here).
3. NIST LAMMPS MD (NVT, N = 10 000), linear-force-shifted 2.5 sigma (``mode="force_shift"``, the
   same as LAMMPS ``lj/smooth/linear``): T* = 1.5, rho* = 0.5: U/N = -2.410 +- 6.3e-5, p = 0.8608 +- 2.0e-4.

Each point: an fcc start (:class:`~rdpe_torch.spawn.Crystal`) at the density, Maxwell-Boltzmann
velocities, a melt at a higher temperature, then the :class:`~rdpe_torch.rules.Langevin`
thermostat (BAOAB) at the target (friction 5 while equilibrating, 1 in production), velocity Verlet, dt = 0.005, float64
(``--thermostat nhc``: the :class:`~rdpe_torch.rules.NoseHooverChain` instead, M = 3, tau 0.2,
N_f = 3 N - 3). Error bars:
one standard error from block averages (10 blocks per world, all worlds pooled). Also: the
energy drift per particle per unit time of NVE runs at dt = 0.005 (float64 and float32) from
the equilibrated point 2 (a least-squares slope of E/N against t, with its standard error from
block means), the RMS fluctuation of E/N, and g(r)'s first peak at point 2 (bin 0.02 sigma)
against Allen & Tildesley's MC configurations (peak 2.493 at r = 1.09, cut-not-shifted 2.5 sigma).
NPT at point 2's temperature and pressure (:class:`~rdpe_torch.barostat.StochasticCellRescaling`
with the thermostat, from an fcc crystal at rho* 0.70): the mean density against point 2's 0.75.

Run: ``python -m rdpe_torch.bench.validate [--quick] [--thermostat langevin|nhc] [--out DIR]`` (writes ``validation.json`` and
``validation.md`` in ``DIR``, default ``benchmarks/results``). ``--quick`` (CI) uses small systems
and short runs: its error bars are wide and it checks the machinery, not the physics.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from .. import observables as ob
from .. import rules as R
from ..barostat import StochasticCellRescaling
from ..simulation import Simulation
from ..spawn import Crystal, Spawn, crystal_box
from .timing import machine_description


@dataclass(frozen=True)
class StatePoint:
    """A published LJ state point and how the engine's LJ rule reproduces its convention."""

    name: str
    temperature: float
    density: float
    cutoff: float
    mode: str
    """``LennardJones``'s cutoff mode for the point's convention (``none`` takes the tail corrections)."""
    energy: float
    energy_error: float
    pressure: float
    pressure_error: float
    source: str


POINTS = (
    StatePoint("nist_srsw_rc3_lrc", 0.85, 0.776, 3.0, "none", -5.5121, 4.55e-4, 6.7714e-3, 1.77e-3,
               "NIST SRSW LJ fluid, NVT MC, N = 500, 3 sigma + standard LRC (https://mmlapps.nist.gov/srs/LJ_PURE/mc.htm)"),
    StatePoint("thol2015_cs2.5", 1.0, 0.75, 2.5, "shift", -4.4287, 0.0, 0.9897, 0.0,
               "Thol et al., Int. J. Thermophys. 36, 25 (2015), cut-and-shifted 2.5 sigma EOS (evaluated with "
               "Allen & Tildesley's eos_lj_module; E = -2.9286 at T = 1, i.e. U/N = -4.4287)"),
    StatePoint("nist_lammps_lfs2.5", 1.5, 0.5, 2.5, "force_shift", -2.410, 6.261e-5, 0.8608, 1.970e-4,
               "NIST LAMMPS MD EOS, linear-force-shifted 2.5 sigma, NVT, N = 10000 "
               "(https://nist.gov/mml/csd/informatics/lammps-md-equation-state-pressure-vs-density-linear-force-shifted-potential-25s)"),
)

RDF_REFERENCE = {"peak": 2.493, "r": 1.09, "source": "Allen & Tildesley, Allen-Tildesley/data pair_distribution_data.zip: "
                 "500 MC configurations, N = 256, LJ cut (not shifted) at 2.5 sigma, rho = 0.75, T = 1.0 (histogram "
                 "as evaluated in shared/reference/trials/physics.md; the engine's potential is cut-and-shifted, a small "
                 "model difference)"}


@dataclass(frozen=True)
class Settings:
    cells: dict
    worlds: int
    melt_steps: int
    equilibration_steps: int
    production_steps: int
    sample_every: int
    drift_steps: int
    dt: float = 0.005
    friction: float = 1.0
    equilibration_friction: float = 5.0
    melt_temperature: float = 2.0
    blocks: int = 10
    thermostat: str = "langevin"
    """``"langevin"`` (BAOAB, ``friction``) or ``"nhc"`` (Nosé-Hoover chain, ``tau``)."""
    tau: float = 0.2
    """The chain's coupling time in production; the same while equilibrating by default: a change
    of tau changes the chain's masses under its running velocities, a transient of its own."""
    equilibration_tau: float = 0.2


FULL = Settings(cells={"nist_srsw_rc3_lrc": 5, "thol2015_cs2.5": 5, "nist_lammps_lfs2.5": 5}, worlds=2,
                melt_steps=400, equilibration_steps=1000, production_steps=4000, sample_every=20,
                drift_steps=4000)
QUICK = Settings(cells={"nist_srsw_rc3_lrc": 4, "thol2015_cs2.5": 3, "nist_lammps_lfs2.5": 3}, worlds=1,
                 melt_steps=60, equilibration_steps=200, production_steps=300, sample_every=10,
                 drift_steps=300, blocks=5)


def block_error(series: torch.Tensor, blocks: int) -> tuple[float, float]:
    """Mean and standard error of ``series [T, B]`` (samples x worlds) from ``blocks`` block means
    per world, all worlds' blocks pooled (independent worlds, blocks longer than the correlation time)."""
    t = series.shape[0] // blocks * blocks
    means = series[:t].reshape(blocks, t // blocks, -1).mean(1).reshape(-1).double()
    return float(means.mean()), float(means.std(unbiased=True) / math.sqrt(means.numel()))


THERMOSTATS = ("langevin", "nhc")


def _thermostat(settings: Settings, temperature: float) -> R.Rule:
    if settings.thermostat == "langevin":
        return R.Langevin(temperature=temperature, friction=settings.friction, name="thermostat")
    if settings.thermostat == "nhc":
        return R.NoseHooverChain(temperature=temperature, tau=settings.tau, name="thermostat")
    raise ValueError(f"Settings.thermostat: expected one of {THERMOSTATS}, got {settings.thermostat!r}")


def _removed(settings: Settings) -> int:
    """Degrees of freedom outside the kinetic temperature: 0 under Langevin (the centre-of-mass
    momentum is not conserved), D = 3 under the chain (it stays zero)."""
    return 0 if settings.thermostat == "langevin" else 3


def make_point(point: StatePoint, cells: int, worlds: int, settings: Settings, dtype=torch.float64,
               seed: int = 0) -> Simulation:
    """An fcc crystal of ``cells^3`` unit cells at the point's density, with Maxwell-Boltzmann
    velocities at the melt temperature, LJ in the point's convention, the thermostat of
    ``settings`` (Langevin by default)."""
    n, bounds = crystal_box("fcc", cells, point.density)
    melt = max(settings.melt_temperature, point.temperature)
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=point.cutoff, mode=point.mode),
             _thermostat(settings, melt), R.WrapWalls()]
    return Simulation(n, rules, num_worlds=worlds, bounds=bounds, spawn=Spawn(Crystal("fcc"), temperature=melt),
                      dt=settings.dt, integrator="verlet", dtype=dtype, seed=seed)


def measure(sim: Simulation, point: StatePoint, removed: int = 0) -> dict[str, torch.Tensor]:
    """One sample ``[B]``: U/N and p in the point's convention, and the kinetic temperature
    (``removed``: 0 under Langevin, whose centre-of-mass momentum is not conserved)."""
    values = ob.thermo(sim, removed=removed)
    n = sim.num_particles
    energy = values["potential"] / n
    press = values["pressure"]
    if point.mode == "none":
        tail = ob.lj_tail(point.density, point.cutoff)
        energy, press = energy + tail["energy"], press + tail["pressure"]
    return {"energy": energy, "pressure": press, "temperature": values["temperature"]}


def _agreement(value: float, error: float, ref: float, ref_error: float) -> float:
    return abs(value - ref) / max(math.sqrt(error * error + ref_error * ref_error), 1e-300)


def _couplings(settings: Settings) -> tuple[dict, dict]:
    """The thermostat's (equilibration, production) coupling parameters."""
    if settings.thermostat == "langevin":
        return {"friction": settings.equilibration_friction}, {"friction": settings.friction}
    return {"tau": settings.equilibration_tau}, {"tau": settings.tau}


NPT_START_DENSITY = 0.70


def run_npt(point: StatePoint, settings: Settings, seed: int = 0) -> dict:
    """NPT at the point's temperature and pressure: the thermostat of ``settings`` and stochastic
    cell rescaling (:mod:`rdpe_torch.barostat`, tau 0.5, a move every 10 steps) from an fcc crystal
    at rho* 0.70; the mean density of the production run against the point's."""
    t0 = time.perf_counter()
    sim = make_point(dataclasses.replace(point, density=NPT_START_DENSITY), settings.cells[point.name],
                     settings.worlds, settings, seed=seed)
    sim.run(settings.melt_steps)
    strong, weak = _couplings(settings)
    sim.set_params("thermostat", temperature=point.temperature, **strong)
    baro = StochasticCellRescaling(pressure=point.pressure, temperature=point.temperature, tau=0.5, every=10,
                                   seed=seed, removed=_removed(settings))
    baro.run(sim, 2 * settings.equilibration_steps)
    sim.set_params("thermostat", **weak)
    records = baro.run(sim, settings.production_steps)
    mean, err = block_error(torch.tensor([[r["density"]] for r in records], dtype=torch.float64), settings.blocks)
    return {"name": point.name, "temperature": point.temperature, "pressure": point.pressure,
            "start_density": NPT_START_DENSITY, "reference_density": point.density, "density": mean,
            "density_error": err, "relative_difference": mean / point.density - 1,
            "sigma": _agreement(mean, err, point.density, 0.0), "num_particles": sim.num_particles,
            "worlds": sim.num_worlds, "barostat": "stochastic cell rescaling (Bernetti & Bussi 2020)",
            "thermostat": settings.thermostat, "clamped_blocks": baro.clamped,
            "seconds": time.perf_counter() - t0}


def run_point(point: StatePoint, settings: Settings, seed: int = 0, rdf_bins: int = 0) -> tuple[dict, Simulation]:
    t0 = time.perf_counter()
    sim = make_point(point, settings.cells[point.name], settings.worlds, settings, seed=seed)
    sim.run(settings.melt_steps)
    strong, weak = _couplings(settings)
    sim.set_params("thermostat", temperature=point.temperature, **strong)
    sim.run(settings.equilibration_steps)
    sim.set_params("thermostat", **weak)
    samples: dict[str, list] = {"energy": [], "pressure": [], "temperature": []}
    g_sum = None
    for _ in range(settings.production_steps // settings.sample_every):
        sim.run(settings.sample_every)
        for key, value in measure(sim, point, _removed(settings)).items():
            samples[key].append(value.detach())
        if rdf_bins:
            r, g = ob.rdf(sim, r_max=point.cutoff, bins=rdf_bins)
            g_sum = g.mean(0) if g_sum is None else g_sum + g.mean(0)
    series = {k: torch.stack(v) for k, v in samples.items()}
    out = {"name": point.name, "source": point.source, "temperature": point.temperature, "density": point.density,
           "cutoff": point.cutoff, "convention": {"none": "truncated + LRC", "shift": "cut and shifted",
                                                  "force_shift": "linear force shifted"}[point.mode],
           "thermostat": settings.thermostat,
           "num_particles": sim.num_particles, "worlds": sim.num_worlds, "samples_per_world": series["energy"].shape[0],
           "reference": {"energy_per_particle": [point.energy, point.energy_error],
                         "pressure": [point.pressure, point.pressure_error]}}
    for key, ref, ref_err in (("energy", point.energy, point.energy_error), ("pressure", point.pressure, point.pressure_error)):
        mean, err = block_error(series[key], settings.blocks)
        label = "energy_per_particle" if key == "energy" else key
        out[label] = {"value": mean, "error": err, "sigma": _agreement(mean, err, ref, ref_err),
                      "difference": mean - ref}
    mean, err = block_error(series["temperature"], settings.blocks)
    out["kinetic_temperature"] = {"value": mean, "error": err, "relative_to_target": mean / point.temperature - 1}
    if g_sum is not None:
        g = g_sum / series["energy"].shape[0]
        k = int(torch.argmax(g))
        out["rdf_first_peak"] = {"peak": float(g[k]), "r": float(r[k]), "bin_width": point.cutoff / rdf_bins,
                                 "reference": RDF_REFERENCE}
    out["seconds"] = time.perf_counter() - t0
    return out, sim


def energy_drift(start: Simulation, steps: int, dtype: torch.dtype, blocks: int) -> dict:
    """NVE from ``start``'s world 0 state (point 2's cut-and-shifted LJ, centre-of-mass velocity
    removed) at ``start.dt``: the least-squares slope of E/N against time (per unit time), its
    standard error, and the RMS fluctuation of E/N about the line."""
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5), R.WrapWalls()]
    box = (start.scene.lower, start.scene.upper)
    n = start.num_particles
    state = start.state
    pos, vel = state.pos[:1].clone(), state.vel[:1].clone()
    vel = vel - vel.mean(1, keepdim=True)

    def spawn(ctx):
        return {"pos": pos.to(ctx.scene.dtype), "vel": vel.to(ctx.scene.dtype)}

    sim = Simulation(n, rules, num_worlds=1, bounds=box, spawn=spawn, dt=start.dt, integrator="verlet", dtype=dtype)
    t0 = time.perf_counter()
    every = max(steps // 400, 1)
    times, energies = [], []
    for k in range(steps // every + 1):
        if k:
            sim.run(every)
        energies.append(float(sim.energy()["total"].double()[0]) / n)
        times.append(k * every * sim.dt)
    seconds = time.perf_counter() - t0
    t = torch.tensor(times, dtype=torch.float64)
    e = torch.tensor(energies, dtype=torch.float64)
    tc = t - t.mean()
    slope = float((tc * (e - e.mean())).sum() / (tc * tc).sum())
    # the slope's error: for noise correlated over times much shorter than a sub-run, the slope of a
    # sub-run 1/blocks as long scatters blocks^(3/2) times more than the whole run's
    m = len(t) // blocks * blocks
    tb, eb = t[:m].reshape(blocks, -1), e[:m].reshape(blocks, -1)
    tbc = tb - tb.mean(1, keepdim=True)
    sub = (tbc * (eb - eb.mean(1, keepdim=True))).sum(1) / (tbc * tbc).sum(1)
    slope_error = float(sub.std(unbiased=True) / math.sqrt(blocks) / blocks)
    fit = e.mean() + slope * tc
    return {"dtype": str(dtype).split(".")[-1], "dt": sim.dt, "steps": steps, "num_particles": n,
            "duration_tau": float(t[-1]), "drift_per_particle_per_tau": slope, "drift_error": slope_error,
            "fluctuation_rms_per_particle": float((e - fit).square().mean().sqrt()),
            "ms_per_step": seconds / max(steps, 1) * 1e3}


def validate(settings: Settings = FULL, seed: int = 0, progress: bool = True, points=POINTS,
             drift: bool = True, npt: bool = True) -> dict:
    """Run the state points (with ``drift``, the NVE drift runs from point 2; with ``npt``, the
    NPT run at point 2's pressure) and return the results (see the module docstring)."""
    results = {"settings": asdict(settings), "points": [], "drift": []}
    start2 = None
    for point in points:
        bins = round(point.cutoff / 0.02) if point.name == "thol2015_cs2.5" else 0
        out, sim = run_point(point, settings, seed=seed, rdf_bins=bins)
        if point.name == "thol2015_cs2.5":
            start2 = sim
        results["points"].append(out)
        if progress:
            print(_point_line(out), flush=True)
    for dtype in (torch.float64, torch.float32) if drift and start2 is not None else ():
        drift = energy_drift(start2, settings.drift_steps, dtype, settings.blocks)
        results["drift"].append(drift)
        if progress:
            print(f"drift {drift['dtype']}: {drift['drift_per_particle_per_tau']:+.2e} +- {drift['drift_error']:.1e} "
                  f"/ tau per particle over {drift['duration_tau']:.0f} tau, fluctuation "
                  f"{drift['fluctuation_rms_per_particle']:.1e}", flush=True)
    thol = [p for p in points if p.name == "thol2015_cs2.5"]
    if npt and thol:  # NPT at point 2's pressure (where point 2 is among those run)
        results["npt"] = run_npt(thol[0], settings, seed=seed)
        if progress:
            n = results["npt"]
            print(f"NPT at T* {n['temperature']}, p* {n['pressure']}: rho* {n['density']:.4f} +- {n['density_error']:.4f} "
                  f"(ref {n['reference_density']}, {100 * n['relative_difference']:+.2f} %), {n['seconds']:.0f} s", flush=True)
    results["all_within_3_sigma"] = all(p[k]["sigma"] <= 3 for p in results["points"]
                                        for k in ("energy_per_particle", "pressure"))
    return results


def _point_line(p: dict) -> str:
    u, pr = p["energy_per_particle"], p["pressure"]
    return (f"{p['name']}: U/N {u['value']:.4f} +- {u['error']:.4f} (ref {p['reference']['energy_per_particle'][0]}, "
            f"{u['sigma']:.1f} sigma), p {pr['value']:.4f} +- {pr['error']:.4f} (ref {p['reference']['pressure'][0]}, "
            f"{pr['sigma']:.1f} sigma), T {p['kinetic_temperature']['value']:.4f}, {p['seconds']:.0f} s")


def markdown(results: dict) -> str:
    """The README table of a validation run."""
    lines = ["| state point | convention | N x worlds | U/N reference | U/N engine | σ | p reference | p engine | σ |",
             "|---|---|---|---|---|---|---|---|---|"]
    for p in results["points"]:
        u, pr, ref = p["energy_per_particle"], p["pressure"], p["reference"]
        ue = f" ± {ref['energy_per_particle'][1]:.2g}" if ref["energy_per_particle"][1] else ""
        pe = f" ± {ref['pressure'][1]:.2g}" if ref["pressure"][1] else ""
        lines.append(f"| T* {p['temperature']}, ρ* {p['density']} | {p['convention']}, rc {p['cutoff']}σ | "
                     f"{p['num_particles']} × {p['worlds']} | {ref['energy_per_particle'][0]}{ue} | "
                     f"{u['value']:.4f} ± {u['error']:.4f} | {u['sigma']:.1f} | {ref['pressure'][0]}{pe} | "
                     f"{pr['value']:.4f} ± {pr['error']:.4f} | {pr['sigma']:.1f} |")
    lines += ["", "| NVE, dt 0.005 | drift of E/N per τ | RMS fluctuation of E/N | run |", "|---|---|---|---|"]
    for d in results["drift"]:
        lines.append(f"| {d['dtype']} | {d['drift_per_particle_per_tau']:+.1e} ± {d['drift_error']:.0e} | "
                     f"{d['fluctuation_rms_per_particle']:.1e} | {d['duration_tau']:.0f} τ, N = {d['num_particles']} |")
    if "npt" in results:
        n = results["npt"]
        lines += ["", f"NPT at T* {n['temperature']}, p* {n['pressure']} ({n['barostat']}, {n['thermostat']}, "
                  f"N = {n['num_particles']} x {n['worlds']}, from ρ* {n['start_density']}): ρ* {n['density']:.4f} ± "
                  f"{n['density_error']:.4f} against {n['reference_density']} ({100 * n['relative_difference']:+.2f} %)."]
    for p in results["points"]:
        if "rdf_first_peak" in p:
            g = p["rdf_first_peak"]
            lines += ["", f"g(r) first peak at T* {p['temperature']}, ρ* {p['density']}: {g['peak']:.3f} at r = {g['r']:.2f} "
                      f"(bin {g['bin_width']:.3f}); reference {g['reference']['peak']} at r = {g['reference']['r']} "
                      f"(Allen & Tildesley MC configurations)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small systems and short runs (CI; wide error bars)")
    parser.add_argument("--out", default="benchmarks/results", help="folder for validation.json and validation.md")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--thermostat", choices=THERMOSTATS, default="langevin",
                        help="the NVT thermostat: Langevin (BAOAB, the default) or a Nose-Hoover chain")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    settings = dataclasses.replace(QUICK if args.quick else FULL, thermostat=args.thermostat)
    results = validate(settings, seed=args.seed)
    results["mode"] = "quick" if args.quick else "full"
    results["seconds"] = time.perf_counter() - t0
    results["machine"] = machine_description("cpu")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "validation.json").write_text(json.dumps(results, indent=2, default=str))
    md = markdown(results)
    (out / "validation.md").write_text(md)
    print(md)
    print(f"wrote {out / 'validation.json'} ({results['seconds']:.0f} s)")
    return results


if __name__ == "__main__":
    main()
