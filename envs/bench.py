"""Environment throughput: env-steps/s of FlockSteer against worlds and particles per world, with
VMAS's flocking scenario on the same device at equal entity count (zero actions for both; above 64
agents VMAS's spawn spacing is scaled so that they fit its arena); and, with ``--agents``, the
multi-agent tasks against their VMAS counterparts (Flocking/flocking, MultiNavigation/navigation,
Dispersion/dispersion) at equal agents: env-steps/s and agent-steps/s (:func:`time_agents`,
:func:`time_vmas_agents`, :func:`compare_agents`). Those scenes differ in their sensing and
physics; with ``--like``, the like-for-like comparison: each :mod:`rdpe_envs.vmas_like` task (VMAS's
scenario with VMAS's physics, observations and rewards; ``tests/test_vmas_like.py`` matches them
step by step) against VMAS's own scenario, same worlds, same random actions (:func:`compare_like`).

Run: ``python -m rdpe_envs.bench [--device cpu|cuda] [--quick] [--agents | --like] [--out DIR]
[--threads N]``. CPU rows state the torch thread count.
"""

from __future__ import annotations

import argparse
import time

import torch

from rdpe_torch.bench.timing import machine_description, markdown_table, write_report
from rdpe_torch.threads import set_threads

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


def time_flocksteer(worlds: int, particles: int, device: str, steps: int, warmup: int = 5,
                    cuda_graph: bool = False, episode_steps: int = 50, sync_every: int | None = None) -> dict:
    """One row: env-steps/s of FlockSteer (``EnvCore``) after ``warmup`` steps, as a training loop
    drives it: uniform random actions drawn on the device each step, and NEXT_STEP restarts of the
    worlds that ended (episodes of ``episode_steps``, so resets happen inside the timed steps).
    ``cuda_graph``, ``sync_every``: the core's options (None: its default)."""
    from . import FlockSteer  # noqa: PLC0415
    from .core import EnvCore  # noqa: PLC0415

    core = EnvCore(FlockSteer(num_particles=particles, max_episode_steps=episode_steps), worlds, device=device,
                   cuda_graph=cuda_graph, sync_every=sync_every)
    core.reset(seed=0)
    gen = torch.Generator(device=device).manual_seed(0)
    done = torch.zeros(worlds, dtype=torch.bool, device=device)

    def step() -> None:
        nonlocal done
        action = torch.rand(worlds, core.action_size, generator=gen, device=device) * 2 - 1
        _, _, terminated, truncated = core.step(action, restart=done)
        done = terminated | truncated

    for _ in range(warmup):
        step()
    rate, ms = _rate(step, worlds, steps, device)
    return {"env": "rdpe FlockSteer", "num_envs": worlds, "particles": particles, "env_steps_per_s": rate,
            "ms_per_step": ms, "overflowed_steps": core.overflowed_steps, "cuda_graph": core.graphed is not None,
            "actions": "uniform random", "episode_steps": episode_steps}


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


VMAS_COUNTERPART = {"Flocking": "flocking", "MultiNavigation": "navigation", "Dispersion": "dispersion"}
AGENT_GRID = [(1, 8), (64, 8), (1024, 8), (4096, 8), (256, 32), (64, 128)]
AGENT_QUICK = [(1, 8), (32, 8)]


def time_agents(task: str, worlds: int, agents: int, device: str, steps: int, warmup: int = 5) -> dict:
    """One row: env-steps/s and agent-steps/s of a multi-agent task (``EnvCore``, zero actions,
    local observations and rewards computed every step as in training) after ``warmup`` steps."""
    from .agent_tasks import AGENT_TASKS  # noqa: PLC0415
    from .core import EnvCore  # noqa: PLC0415

    core = EnvCore(AGENT_TASKS[task](num_particles=agents, max_episode_steps=10**9), worlds, device=device, seed=0)
    action = torch.zeros(worlds, agents, core.action_size, device=device)
    for _ in range(warmup):
        core.step(action)
    rate, ms = _rate(lambda: core.step(action), worlds, steps, device)
    return {"env": f"rdpe {task}", "task": task, "num_envs": worlds, "agents": agents, "env_steps_per_s": rate,
            "agent_steps_per_s": rate * agents, "ms_per_step": ms, "threads": torch.get_num_threads()}


def time_vmas_agents(task: str, worlds: int, agents: int, device: str, steps: int, warmup: int = 2) -> dict:
    """One row: VMAS's counterpart scenario of ``task`` with ``agents`` agents (zero actions).
    Raises ImportError without vmas (the bench extra)."""
    import vmas  # noqa: PLC0415

    scenario = VMAS_COUNTERPART[task]
    kwargs = {"n_agents": agents}
    if scenario == "flocking":  # as time_vmas: scale the spawn spacing so that many agents fit
        kwargs["min_dist_between_entities"] = 0.15 * min(1.0, (64 / agents) ** 0.5)
    env = vmas.make_env(scenario, num_envs=worlds, device=device, continuous_actions=True, seed=0, **kwargs)
    actions = [torch.zeros(worlds, 2, device=device)] * agents
    for _ in range(warmup):
        env.step(actions)
    rate, ms = _rate(lambda: env.step(actions), worlds, steps, device)
    return {"env": f"VMAS {scenario}", "task": task, "num_envs": worlds, "agents": agents, "env_steps_per_s": rate,
            "agent_steps_per_s": rate * agents, "ms_per_step": ms, "threads": torch.get_num_threads()}


def compare_agents(grid, device: str, steps: int, tasks=tuple(VMAS_COUNTERPART)) -> list[dict]:
    """Rows of :func:`time_agents` and :func:`time_vmas_agents` for every task and (worlds, agents)."""
    rows = []
    for task in tasks:
        for worlds, agents in grid:
            for timer, n in ((time_agents, steps), (time_vmas_agents, max(2, steps // 4))):
                try:
                    row = timer(task, worlds, agents, device, n)
                except ImportError:
                    print("VMAS: not installed (pip install vmas)", flush=True)
                    continue
                rows.append(row)
                print(f"{row['env']} {worlds} x {agents} agents: {row['env_steps_per_s']:,.0f} env-steps/s, "
                      f"{row['agent_steps_per_s']:,.0f} agent-steps/s ({row['ms_per_step']:.1f} ms/step)", flush=True)
    return rows


def _agents_markdown(machine, rows) -> str:
    by_key: dict = {}
    for r in rows:
        by_key.setdefault((r["task"], r["num_envs"], r["agents"]), {})[r["env"].split()[0]] = r["agent_steps_per_s"]
    table = []
    for (task, worlds, agents), rates in by_key.items():
        ours, theirs = rates.get("rdpe"), rates.get("VMAS")
        table.append([f"{task} / {VMAS_COUNTERPART[task]}", f"{worlds:,}", agents, f"{ours:,.0f}" if ours else "–",
                      f"{theirs:,.0f}" if theirs else "–", f"{ours / theirs:.1f}×" if ours and theirs else "–"])
    where = machine.get("gpu", machine["cpu"])
    threads = rows[0]["threads"] if rows else "?"
    return (f"Agent-steps per second (env-steps/s × agents), zero actions, {where}, torch {machine['torch']}, "
            f"{threads} thread(s); rdpe steps include every agent's local observation and reward.\n\n"
            + markdown_table(["task / VMAS scenario", "num_envs", "agents", "rdpe agent-steps/s", "VMAS agent-steps/s",
                              "ratio"], table))


LIKE_GRID = [1, 64, 1024]
LIKE_QUICK = [1, 16]


def _like_pair(name: str, worlds: int, device: str, steps: int, seed: int = 0, compile: bool | None = None,
               compile_step: bool = False):
    """``steps`` env steps of our task (``compile``: the task's option; ``compile_step``: the env
    core's) and of VMAS's scenario (one
    call each), from the same pre-drawn uniform random actions (in the task's action range).
    Raises ImportError without vmas."""
    import vmas  # noqa: PLC0415

    from .core import EnvCore  # noqa: PLC0415
    from .vmas_like import VMAS_TASKS  # noqa: PLC0415

    task = VMAS_TASKS[name](max_episode_steps=10 ** 9, compile=compile)
    core = EnvCore(task, worlds, device=device, seed=seed, compile_step=compile_step)
    env = vmas.make_env(task.vmas_scenario, num_envs=worlds, device=device, continuous_actions=True, seed=seed,
                        max_steps=None)
    gen = torch.Generator(device=device).manual_seed(seed)
    m, u = task.num_agents, task.action_high[0]
    actions = [torch.rand(worlds, m, 2, generator=gen, device=device) * 2 - 1 for _ in range(steps)]
    per_agent = [[a[:, i] * u for i in range(m)] for a in actions]

    def ours() -> None:
        for a in actions:
            core.step(a)

    def theirs() -> None:
        for a in per_agent:
            env.step(a)

    return task, core, ours, theirs


def compare_like(names, worlds_grid, device: str, steps: int, repeats: int = 5,
                 compile: bool | None = None, compile_step: bool = False) -> list[dict]:
    """Rows: env-steps/s of every :mod:`rdpe_envs.vmas_like` task and its VMAS scenario, the median of
    ``repeats`` timed blocks of ``steps`` steps, interleaved (rdpe, VMAS, rdpe, ...: a slow spell of a
    shared machine hits both), warm-up blocks excluded; uniform random actions, no resets.
    ``compile``: the tasks' option (None: their default, compiled on CUDA); ``compile_step``: the
    env cores' (the captured pass compiled as one function)."""
    from rdpe_torch.bench.timing import time_interleaved  # noqa: PLC0415

    rows = []
    for name in names:
        for worlds in worlds_grid:
            try:
                task, core, ours, theirs = _like_pair(name, worlds, device, steps, compile=compile,
                                                      compile_step=compile_step)
            except ImportError:
                print("VMAS: not installed (pip install vmas)", flush=True)
                return rows
            timings, _ = time_interleaved({"rdpe": ours, "VMAS": theirs}, repeats=repeats, warmup=1, device=device)
            row = {"task": name, "scenario": task.vmas_scenario, "num_envs": worlds, "agents": task.num_agents,
                   "entities": task.num_particles, "steps_per_block": steps, "repeats": repeats,
                   "threads": torch.get_num_threads(), "actions": "uniform random",
                   "compiled": task.physics(core.sim).compile, "compile_step": compile_step}
            for who, t in timings.items():
                row[f"{who}_env_steps_per_s"] = worlds * steps / t.median
                row[f"{who}_env_steps_per_s_range"] = (worlds * steps / t.maximum, worlds * steps / t.minimum)
            rows.append(row)
            print(f"{name} / VMAS {task.vmas_scenario}, {worlds} worlds: rdpe {row['rdpe_env_steps_per_s']:,.0f}, "
                  f"VMAS {row['VMAS_env_steps_per_s']:,.0f} env-steps/s "
                  f"({row['rdpe_env_steps_per_s'] / row['VMAS_env_steps_per_s']:.1f}x)", flush=True)
    return rows


def _like_markdown(machine, rows) -> str:
    table = [[f"{r['task']} / `{r['scenario']}`", r["entities"], f"{r['num_envs']:,}",
              f"{r['rdpe_env_steps_per_s']:,.0f}", f"{r['VMAS_env_steps_per_s']:,.0f}",
              f"{r['rdpe_env_steps_per_s'] / r['VMAS_env_steps_per_s']:.1f}×",
              "yes" if r.get("compiled") else "no"] for r in rows]
    where = machine.get("gpu", machine["cpu"])
    threads = rows[0]["threads"] if rows else "?"
    steps, repeats = (rows[0]["steps_per_block"], rows[0]["repeats"]) if rows else ("?", "?")
    return (f"Like-for-like env-steps per second (VMAS's scenarios, VMAS's physics on both sides), uniform random "
            f"actions, {where}, torch {machine['torch']}, {threads} thread(s); median of {repeats} interleaved "
            f"blocks of {steps} steps, warm-up excluded; both steps include every agent's observation and "
            f"reward.\n\n"
            + markdown_table(["task / VMAS scenario", "entities", "num_envs", "rdpe env-steps/s", "VMAS env-steps/s",
                              "ratio", "rdpe compiled"], table))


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
    return (f"Environment steps per second, zero actions, {where}, torch {machine['torch']}, "
            f"{torch.get_num_threads()} thread(s) "
            f"(FlockSteer: boids with Separate/Cohere/Align steered per world; VMAS: its flocking scenario).\n\n"
            + markdown_table(header, table))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--agents", action="store_true", help="the multi-agent tasks against VMAS instead")
    parser.add_argument("--like", action="store_true",
                        help="the like-for-like VMAS scenarios (rdpe_envs.vmas_like) against VMAS instead")
    parser.add_argument("--tasks", default=None, help="with --like: comma-separated task names (default: all)")
    parser.add_argument("--worlds", default=None, help="with --like: comma-separated world counts")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch threads on the CPU (default: torch's)")
    parser.add_argument("--compile", choices=("default", "on", "off"), default="default",
                        help="with --like: the tasks' torch.compile option (default: on CUDA only)")
    parser.add_argument("--compile-step", action="store_true",
                        help="with --like: EnvCore(compile_step=True), the captured pass compiled as one function")
    args = parser.parse_args(argv)
    if args.threads:  # the engine's policy (it sets torch's count per call) and torch's
        set_threads(args.threads)
        torch.set_num_threads(args.threads)
    machine = machine_description(args.device)
    if args.like:
        from .vmas_like import VMAS_TASKS  # noqa: PLC0415

        names = args.tasks.split(",") if args.tasks else list(VMAS_TASKS)
        grid = [int(w) for w in args.worlds.split(",")] if args.worlds else (LIKE_QUICK if args.quick else LIKE_GRID)
        compile = {"default": None, "on": True, "off": False}[args.compile]
        rows = compare_like(names, grid, args.device, 4 if args.quick else args.steps, args.repeats, compile,
                            args.compile_step)
        md = _like_markdown(machine, rows)
        path = write_report(args.out, f"vmas_like_{args.device}", machine, rows, md)
        print(md)
        print(f"wrote {path}")
        return
    if args.agents:
        rows = compare_agents(AGENT_QUICK if args.quick else AGENT_GRID, args.device, 4 if args.quick else args.steps)
        md = _agents_markdown(machine, rows)
        path = write_report(args.out, f"agents_{args.device}", machine, rows, md)
        print(md)
        print(f"wrote {path}")
        return
    rows = run(QUICK if args.quick else GRID, args.device, 4 if args.quick else args.steps)
    md = _markdown(machine, rows)
    path = write_report(args.out, f"envs_{args.device}", machine, rows, md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
