"""A policy trained by backpropagation through the dynamics (analytic policy gradients over short
windows, SHAC-style without a critic) with the functional environment step
(:mod:`rdpe_envs.functional`), on a per-particle multi-agent task.

One MLP shared by the agents maps each agent's local observation to its acceleration. Each update
rolls ``--window`` steps of ``--worlds`` worlds with ``fenv.step``, maximizes the window's mean
reward by gradient ascent through the simulation, and continues from the detached end state;
every ``max_episode_steps`` steps the worlds start new episodes. The budget is counted in
environment steps (worlds x steps), as PPO's frames are, so the returns compare with
``benchmarks/ENV_BASELINES.md``'s MAPPO column at the same number of steps.

Run: OMP_NUM_THREADS=1 python examples/bptt_agents.py [--task MultiNavigation] [--steps 40000] [--smoke]
"""

from __future__ import annotations

import argparse
import time

import torch

from rdpe_envs import AGENT_TASKS, EnvCore
from rdpe_envs import evaluation as E


class Policy(torch.nn.Module):
    """Shared by the agents: local observation ``[..., O]`` -> action ``[..., A]`` in (-1, 1)."""

    def __init__(self, obs: int, act: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(obs, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden),
                                       torch.nn.Tanh(), torch.nn.Linear(hidden, act))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


def train(task_name: str, steps: int, worlds: int, window: int, lr: float, seed: int = 0, log=print,
          **task_kwargs) -> Policy:
    torch.manual_seed(seed)
    task = AGENT_TASKS[task_name](**task_kwargs)
    core = EnvCore(task, worlds, seed=seed)
    fenv = core.functional()
    policy = Policy(task.observation_size, task.action_size)
    optim = torch.optim.Adam(policy.parameters(), lr=lr)
    done_steps, episode = 0, 0
    while done_steps < steps:
        core.reset(seed=[seed * 1_000_003 + episode * worlds + w for w in range(worlds)])  # fresh episodes
        episode += 1
        state, obs = fenv.initial(), core.obs
        for _ in range(0, task.max_episode_steps, window):
            total = 0.0
            for _ in range(window):
                state, obs, reward, _ = fenv.step(state, policy(obs))
                total = total + reward.mean()
            optim.zero_grad()
            (-total / window).backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optim.step()
            state = type(state)(state.particles.detach(), {k: v.detach() for k, v in state.task.items()},
                                state.episode_step)
            obs = obs.detach()
            done_steps += worlds * window
        # (a world whose agents all arrived keeps collecting the bonus: the functional step has no autoreset)
        log(f"  {done_steps:7d} env steps: last window's mean reward per step {float(total.detach()) / window:+.3f}")
    return policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="MultiNavigation", choices=sorted(AGENT_TASKS))
    parser.add_argument("--steps", type=int, default=40_000, help="environment steps (worlds x steps)")
    parser.add_argument("--worlds", type=int, default=32)
    parser.add_argument("--window", type=int, default=10, help="steps backpropagated through per update")
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    steps, worlds, seeds = (40, 2, E.SEEDS[:2]) if args.smoke else (args.steps, args.worlds, E.SEEDS)
    kwargs = {"max_episode_steps": 20} if args.smoke else {}
    t0 = time.perf_counter()
    policy = train(args.task, steps, worlds, args.window, args.lr, **kwargs)
    seconds = time.perf_counter() - t0

    def act(core, obs):
        with torch.no_grad():
            return policy(obs)

    task = AGENT_TASKS[args.task]
    print(f"{args.task}, {len(seeds)} evaluation episodes (team return ± std, success rate), "
          f"BPTT trained on {steps} env steps in {seconds:.0f} s:")
    for name, p in (("random", E.random_policy(0)), ("zero", E.zero_policy), ("scripted", E.scripted_policy),
                    ("BPTT", act)):
        print(f"  {name:12s} {E.run_episodes(task(**kwargs), p, seeds)}")


if __name__ == "__main__":
    main()
