"""Environment throughput: env-steps/s of FlockSteer against worlds and particles per world, with
VMAS's flocking scenario on the same device at equal entity count (zero actions for both; above 64
agents VMAS's spawn spacing is scaled so that they fit its arena).

Run: ``python -m rdpe_envs.bench [--device cpu|cuda] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import time

import torch

from rdpe_torch.bench.timing import machine_description, markdown_table, write_report

GRID = [(1, 64), (64, 64), (1024, 64), (4096, 64), (16384, 64), (256, 256), (64, 1024)]
QUICK = [(1, 64), (64, 64), (256, 64)]


def _rate(step, worlds: int, steps: int, device: str) -> tuple[float, float]:
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    dt = time.perf_counter() - t0
    return worlds * steps / dt, dt / steps * 1e3


def time_flocksteer(worlds: int, particles: int, device: str, steps: int, warmup: int = 5) -> dict:
    """One row: env-steps/s of FlockSteer (``EnvCore``, zero actions) after ``warmup`` steps."""
    from . import FlockSteer  # noqa: PLC0415
    from .core import EnvCore  # noqa: PLC0415

    core = EnvCore(FlockSteer(num_particles=particles), worlds, device=device)
    core.reset(seed=0)
    action = torch.zeros(worlds, 3, device=device)
    for _ in range(warmup):
        core.step(action)
    rate, ms = _rate(lambda: core.step(action), worlds, steps, device)
    return {"env": "rdpe FlockSteer", "num_envs": worlds, "particles": particles, "env_steps_per_s": rate,
            "ms_per_step": ms, "overflowed_steps": core.overflowed_steps}


def time_vmas(worlds: int, particles: int, device: str, steps: int, warmup: int = 2) -> dict:
    """One row: env-steps/s of VMAS's flocking scenario with ``particles`` agents (zero actions).

    Raises ImportError without vmas (the bench extra).
    """
    import vmas  # noqa: PLC0415

    # VMAS spawns agents at least min_dist_between_entities (0.15) apart in a fixed arena: scale it
    # down so that more than 64 agents fit at the 64-agent packing density (else its spawner loops)
    spacing = 0.15 * min(1.0, (64 / particles) ** 0.5)
    env = vmas.make_env("flocking", num_envs=worlds, device=device, continuous_actions=True, n_agents=particles,
                        seed=0, min_dist_between_entities=spacing)
    actions = [torch.zeros(worlds, 2, device=device)] * particles
    for _ in range(warmup):
        env.step(actions)
    rate, ms = _rate(lambda: env.step(actions), worlds, steps, device)
    return {"env": "VMAS flocking", "num_envs": worlds, "particles": particles, "env_steps_per_s": rate, "ms_per_step": ms}


def run(grid, device: str, steps: int):
    rows = []
    for worlds, particles in grid:
        row = time_flocksteer(worlds, particles, device, steps)
        rows.append(row)
        print(f"rdpe FlockSteer {worlds} x {particles}: {row['env_steps_per_s']:,.0f} env-steps/s "
              f"({row['ms_per_step']:.1f} ms/step)", flush=True)
        try:
            row = time_vmas(worlds, particles, device, max(2, steps // 4))
        except ImportError:
            print("VMAS: not installed (pip install vmas)", flush=True)
            continue
        rows.append(row)
        print(f"VMAS flocking {worlds} x {particles}: {row['env_steps_per_s']:,.0f} env-steps/s "
              f"({row['ms_per_step']:.1f} ms/step)", flush=True)
    return rows


def _markdown(machine, rows) -> str:
    by_key = {}
    for r in rows:
        by_key.setdefault((r["num_envs"], r["particles"]), {})[r["env"]] = r["env_steps_per_s"]
    header = ["num_envs", "particles / world", "rdpe env-steps/s", "VMAS env-steps/s", "ratio"]
    table = []
    for (worlds, particles), rates in by_key.items():
        ours, theirs = rates.get("rdpe FlockSteer"), rates.get("VMAS flocking")
        table.append([f"{worlds:,}", particles, f"{ours:,.0f}" if ours else "–", f"{theirs:,.0f}" if theirs else "–",
                      f"{ours / theirs:.1f}×" if ours and theirs else "–"])
    where = machine.get("gpu", machine["cpu"])
    return (f"Environment steps per second, zero actions, {where}, torch {machine['torch']} "
            f"(FlockSteer: boids with Separate/Cohere/Align steered per world; VMAS: its flocking scenario).\n\n"
            + markdown_table(header, table))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    rows = run(QUICK if args.quick else GRID, args.device, 4 if args.quick else args.steps)
    machine = machine_description(args.device)
    md = _markdown(machine, rows)
    path = write_report(args.out, f"envs_{args.device}", machine, rows, md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
