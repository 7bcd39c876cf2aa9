"""Probe: BenchMARL's algorithms on this package's multi-agent tasks, through a ``TaskClass``.

BenchMARL 1.5.2 pins ``torchrl>=0.10,<0.12``; this project needs ``torchrl>=0.15``, so the two do
not install together and BenchMARL is no extra of this project. This script shows what it takes
on torchrl 0.15: BenchMARL installed without its dependencies (plus ``pyyaml``), one alias
(``torchrl.collectors.SyncDataCollector``, renamed ``Collector`` in torchrl 0.15) and the
``RdpeTask`` class below. It trains a few iterations and prints BenchMARL's mean return.

    pip install --no-deps --target /tmp/bmlib benchmarl==1.5.2 && pip install --target /tmp/bmlib pyyaml
    PYTHONPATH=/tmp/bmlib OMP_NUM_THREADS=1 python benchmarks/benchmarl_probe.py --algorithm mappo [--iters 2]

Tried on torch 2.13 CPU, torchrl 0.15.0, tensordict 0.15.7: MAPPO, IPPO and MASAC each ran 2
iterations on Flocking (4 agents, 20-step episodes).
"""

from __future__ import annotations

import argparse
import copy
import tempfile

import torchrl.collectors

if not hasattr(torchrl.collectors, "SyncDataCollector"):  # torchrl >= 0.15
    torchrl.collectors.SyncDataCollector = torchrl.collectors.Collector

from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig  # noqa: E402
from benchmarl.environments.common import TaskClass  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402

import rdpe_envs  # noqa: E402


class RdpeTask(TaskClass):
    """A BenchMARL task over :class:`rdpe_envs.AgentTorchRLEnv` (``name``: a multi-agent task,
    ``config``: its arguments, e.g. ``max_episode_steps``, ``num_particles``)."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = copy.deepcopy(self.config)
        return lambda: rdpe_envs.AgentTorchRLEnv(self.name, num_envs, seed=seed, device=device, **config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env) -> bool:
        return False

    def max_steps(self, env) -> int:
        return env.task.max_episode_steps

    def group_map(self, env):
        return env.group_map

    def state_spec(self, env):
        return None

    def action_mask_spec(self, env):
        return None

    def observation_spec(self, env):
        spec = env.full_observation_spec_unbatched.clone()
        del spec["info"]  # the task's metrics (root level), not an observation
        return spec

    def info_spec(self, env):
        return None

    def action_spec(self, env):
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "rdpe"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="mappo", choices=["mappo", "ippo", "masac"])
    parser.add_argument("--task", default="Flocking", choices=sorted(rdpe_envs.AGENT_TASKS))
    parser.add_argument("--iters", type=int, default=2)
    args = parser.parse_args()
    algorithm = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[args.algorithm]
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters = args.iters
    cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = 400
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = 10
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 200
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size, cfg.off_policy_init_random_frames = 2, 64, 0
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_interval = False, [], False, 0
    cfg.save_folder = tempfile.mkdtemp()
    task = RdpeTask(name=args.task, config={"max_episode_steps": 20, "num_particles": 4})
    experiment = Experiment(task=task, algorithm_config=algorithm.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=cfg)
    experiment.run()
    print(f"BenchMARL {args.algorithm} ran {experiment.n_iters_performed} iterations on {args.task}")


if __name__ == "__main__":
    main()
