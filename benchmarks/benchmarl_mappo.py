"""BenchMARL's MAPPO on Flocking through :mod:`rdpe_envs.benchmarl_task`: the trained policy
against the same policy untrained, on the baseline tables' evaluation seeds.

Needs the ``marl`` extra (``pip install -c constraints.txt -e '.[marl]'``). Not run in CI
(``tests/test_benchmarl.py`` trains two iterations there). BenchMARL's MAPPO and MLP configs
from its YAML files; the experiment's batch, epochs, minibatch and learning rate set for a CPU
(one episode of each of ``--envs`` worlds per batch, 10 epochs of 512-frame minibatches, lr
3e-4, as ``rdpe_envs.training.train_torchrl_mappo``). Each policy (deterministic: the mean
action) plays one episode per seed of ``rdpe_envs.evaluation.SEEDS`` (32 episodes); returns are
the mean over agents of each agent's sum of rewards, as ``benchmarks/ENV_BASELINES.md``.

    OMP_NUM_THREADS=1 python benchmarks/benchmarl_mappo.py [--frames 48000] [--seeds 0 1 2] [--task Flocking]

Measured (that command, BenchMARL 1.5.2, torchrl 0.11.1, torch 2.13 CPU, one torch thread, a
shared 2-core AMD EPYC at 1-minute load 3.6-5): random -89.78 ± 12.57, zero -88.77 ± 15.01;

| training seed | untrained MAPPO | after 48,000 frames (15 iterations) | training wall |
|---|---|---|---|
| 0 | -72.12 ± 20.86 (0 %) | 4.02 ± 6.85 (91 %) | 102 s |
| 1 | -72.26 ± 14.05 (0 %) | 6.10 ± 6.13 (81 %) | 73 s |
| 2 | -76.16 ± 20.98 (0 %) | 4.10 ± 6.66 (78 %) | 64 s |

(benchmarks/ENV_BASELINES.md, for scale: TorchRL PPO 16.9 ± 4.7 at 150k frames, scripted 22.6.)
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from rdpe_envs import AGENT_TASKS
from rdpe_envs import evaluation as E
from rdpe_envs.benchmarl_task import RdpeTask, member_name
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type


def experiment(task: str, frames: int, envs: int, seed: int) -> Experiment:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    horizon = AGENT_TASKS[task].max_episode_steps
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = envs * horizon, envs
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size, cfg.lr = 10, 512, 3e-4
    cfg.max_n_frames, cfg.max_n_iters = frames, None
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_interval = False, [], False, 0
    cfg.save_folder = tempfile.mkdtemp()
    return Experiment(task=RdpeTask[member_name(task)].get_task(config={}),
                      algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=cfg)


def as_policy(module) -> E.Policy:
    """BenchMARL's policy module as an evaluation policy (the deterministic action)."""

    def policy(core, observation: torch.Tensor) -> torch.Tensor:
        td = TensorDict({"agents": TensorDict(observation=observation, batch_size=observation.shape[:2])},
                        batch_size=observation.shape[:1])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return module(td)["agents", "action"]

    return policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Flocking", choices=sorted(AGENT_TASKS))
    parser.add_argument("--frames", type=int, default=48_000, help="environment steps (per world, summed over worlds)")
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = AGENT_TASKS[args.task]()
    print(f"{args.task}: {len(E.SEEDS)} evaluation episodes (seeds {E.SEEDS[0]}-{E.SEEDS[-1]}), "
          f"team return ± std (success rate); torch threads {torch.get_num_threads()}")
    print(f"  random        {E.run_episodes(task, E.random_policy(0))}")
    print(f"  zero          {E.run_episodes(task, E.zero_policy)}")
    for seed in args.seeds:
        exp = experiment(args.task, args.frames, args.envs, seed)
        untrained = E.run_episodes(task, as_policy(exp.policy))
        start = time.perf_counter()
        exp.run()
        wall = time.perf_counter() - start
        trained = E.run_episodes(task, as_policy(exp.policy))
        print(f"  seed {seed}: untrained MAPPO {untrained}; after {exp.total_frames} frames "
              f"({exp.n_iters_performed} iterations, {wall:.0f} s) {trained}")


if __name__ == "__main__":
    main()
