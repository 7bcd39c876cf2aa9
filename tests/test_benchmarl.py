"""BenchMARL's algorithms on the multi-agent tasks through :mod:`rdpe_envs.benchmarl_task`: the
task enum and its specs for every task, argument errors, MAPPO training a few iterations on
Flocking (the batches' rewards, episode returns and horizon, the losses, the parameters), IPPO
and MASAC smoke runs. Needs the ``marl`` extra (CI runs this file in its second venv)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest
import torch

pytest.importorskip("benchmarl", reason="BenchMARL is not installed (pip install -e '.[marl]'; CI's marl venv has it)")

from benchmarl.algorithms import IppoConfig, IqlConfig, MappoConfig, MasacConfig, QmixConfig  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.experiment.callback import Callback  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402
from rdpe_envs.benchmarl_task import TASK_NAMES, RdpeTask, RdpeTaskClass, member_name  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

AGENTS, HORIZON, ENVS = 4, 20, 10  # one 20-step episode per world and batch of 200 frames


def test_one_member_per_task_name_and_its_defaults():
    assert [m.name for m in RdpeTask] == [member_name(n) for n in TASK_NAMES]
    assert member_name("MultiNavigation") == "MULTI_NAVIGATION" and member_name("VmasGiveWay") == "VMAS_GIVE_WAY"
    for member, name in zip(RdpeTask, TASK_NAMES):
        task = member.get_from_yaml()  # no file in BenchMARL's conf/task: the task's own defaults
        assert isinstance(task, RdpeTaskClass) and task.task_name == name and task.config == {}
    assert RdpeTaskClass("Flocking", None).task_name == "Flocking"  # the task name itself works too


def test_get_from_yaml_reads_task_arguments(tmp_path):
    path = tmp_path / "flocking.yaml"
    path.write_text("defaults:\n  - _self_\nnum_particles: 3\nmax_episode_steps: 9\n")
    task = RdpeTask.FLOCKING.get_from_yaml(str(path))
    assert task.config == {"num_particles": 3, "max_episode_steps": 9}
    env = task.get_env_fun(2, True, 0, "cpu")()
    assert env.n_agents == 3 and task.max_steps(TransformedEnv(env)) == 9


@pytest.mark.parametrize("name", TASK_NAMES)
def test_specs_group_map_horizon_and_render_of_every_task(name):
    steps = 6
    task = RdpeTask[member_name(name)].get_task(config={"max_episode_steps": steps})
    base = task.get_env_fun(2, True, 0, "cpu")()
    env = TransformedEnv(base)  # BenchMARL's test env: the task's transforms (none) around it
    teams = base.task.groups()  # one group "agents" of every agent, or the task's teams (VmasTag)
    expected = ({"agents": [f"agent_{i}" for i in range(base.n_agents)]} if list(teams) == ["agents"]
                else {g: [f"{g}_{k}" for k in range(len(members))] for g, members in teams.items()})
    assert task.group_map(env) == expected
    assert task.max_steps(env) == steps
    obs, act = task.observation_spec(env), task.action_spec(env)
    assert set(obs.keys(True, True)) == {(g, "observation") for g in teams}  # the root "info" is not observed
    assert set(act.keys(True, True)) == {(g, "action") for g in teams}
    for g, members in teams.items():
        size = len(base.task.group_observation_bounds(g)[0])
        assert obs[g, "observation"].shape == (len(members), size)
        assert act[g, "action"].shape == (len(members), base.task.action_size)
        assert (act[g, "action"].space.low == -1).all() and (act[g, "action"].space.high == 1).all()
    assert task.state_spec(env) is None and task.info_spec(env) is None and task.action_mask_spec(env) is None
    assert task.supports_continuous_actions() and task.supports_discrete_actions()
    train_env = TransformedEnv(base, task.get_reward_sum_transform(base))  # and its training env
    rollout = train_env.rollout(steps, break_when_any_done=False)
    done = rollout["next", "done"].squeeze(-1)
    assert not done[:, :-1].any() and done[:, -1].all()  # episodes end at max_steps, not before
    for g in teams:
        for t in range(steps):  # the spec BenchMARL builds its models from holds what the env returns
            assert obs[g, "observation"].is_in(rollout[0, t][g, "observation"])
        returns = rollout["next", g, "episode_reward"][:, -1]  # BenchMARL's RewardSum over the env's rewards
        torch.testing.assert_close(returns, rollout["next", g, "reward"].sum(1))
    frame = task.render_callback(None, env, rollout)
    assert frame.shape == (base.render_size, base.render_size, 3) and frame.dtype.name == "uint8"


def test_bad_names_and_arguments_are_refused():
    with pytest.raises(ValueError, match="name: unknown multi-agent task 'Herding'"):
        RdpeTaskClass("Herding", {})
    with pytest.raises(ValueError, match=r"config: \['seed'\] are set by BenchMARL"):
        RdpeTask.FLOCKING.get_task(config={"seed": 3})
    with pytest.raises(ValueError, match="num_particles"):
        RdpeTask.FLOCKING.get_task(config={"num_particles": 0})
    with pytest.raises(TypeError, match="config: expected a dict"):
        RdpeTaskClass("Flocking", [("num_particles", 3)])
    with pytest.raises(ValueError, match=r"config: \['discrete_actions'\] are set by BenchMARL"):
        RdpeTask.FLOCKING.get_task(config={"discrete_actions": True})


def test_log_info_is_the_success_rate_of_the_episodes_that_ended():
    from tensordict import TensorDict

    done = torch.tensor([[False, True, False], [False, False, True]])[..., None]  # [worlds, steps, 1]
    success = torch.tensor([[True, False, True], [True, True, True]])  # met mid-episode does not count
    batch = TensorDict({"next": {"done": done, "info": {"is_success": success}}}, batch_size=(2, 3))
    assert RdpeTaskClass.log_info(batch) == {"collection/info/is_success_at_done": 0.5}
    assert RdpeTaskClass.log_info(batch.exclude(("next", "info"))) == {}
    batch["next", "done"] = torch.zeros_like(done)
    assert RdpeTaskClass.log_info(batch) == {}  # no episode ended: nothing to log


@pytest.mark.parametrize("name", ["Flocking", "VmasNavigation"])
def test_discrete_actions_are_one_choice_of_3_to_the_a_per_agent(name):
    task = RdpeTask[member_name(name)].get_task(config={"max_episode_steps": 4})
    continuous = TransformedEnv(task.get_env_fun(2, True, 0, "cpu")())
    discrete = TransformedEnv(task.get_env_fun(2, False, 0, "cpu")())
    m, a = continuous.n_agents, continuous.base_env.task.action_size
    spec = task.action_spec(discrete)["agents", "action"]
    assert spec.shape == (m,) and spec.dtype == torch.int64 and spec.space.n == 3**a
    assert task.observation_spec(discrete) == task.observation_spec(continuous)
    # choice 3^A - 1 is +1 on every axis (VMAS's mapping): the same step as the continuous action 1
    td_c, td_d = continuous.reset(), discrete.reset()
    td_c["agents", "action"] = torch.ones(2, m, a)
    td_d["agents", "action"] = torch.full((2, m), 3**a - 1)
    torch.testing.assert_close(continuous.step(td_c)["next", "agents", "observation"],
                               discrete.step(td_d)["next", "agents", "observation"], rtol=0, atol=0)


class _Record(Callback):
    """Keeps the collected batches and each training step's losses."""

    def __init__(self):
        super().__init__()
        self.batches, self.losses = [], []

    def on_batch_collected(self, batch):
        self.batches.append(batch.detach().clone())

    def on_train_end(self, training_td, group):
        self.losses.append(training_td.detach().clone())


def _experiment(algorithm, record: Callback, iters: int = 2, **config) -> Experiment:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = iters, None
    cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = ENVS * HORIZON
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = ENVS
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 2, 100
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size, cfg.off_policy_init_random_frames = 2, 64, 0
    cfg.lr = 1e-3
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_interval = False, [], False, 0
    cfg.save_folder = tempfile.mkdtemp()
    for key, value in config.items():
        setattr(cfg, key, value)
    task = RdpeTask.FLOCKING.get_task(config={"max_episode_steps": HORIZON, "num_particles": AGENTS})
    return Experiment(task=task, algorithm_config=algorithm.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=cfg, callbacks=[record])


def _policy_parameters(experiment: Experiment) -> list[torch.Tensor]:
    return [p.detach().clone() for p in experiment.policy.parameters()]


def test_mappo_trains_on_flocking():
    record = _Record()
    experiment = _experiment(MappoConfig, record)
    before = _policy_parameters(experiment)
    experiment.run()
    assert experiment.n_iters_performed == 2 and experiment.total_frames == 2 * ENVS * HORIZON
    assert len(record.batches) == 2 and len(record.losses) == 2
    for batch in record.batches:
        assert batch.batch_size == (ENVS, HORIZON)
        assert batch["agents", "observation"].shape[:3] == (ENVS, HORIZON, AGENTS)
        assert batch["agents", "action"].shape == (ENVS, HORIZON, AGENTS, 2)
        reward = batch["next", "agents", "reward"]
        assert reward.shape == (ENVS, HORIZON, AGENTS, 1) and torch.isfinite(reward).all() and reward.abs().sum() > 0
        done = batch["next", "done"].squeeze(-1)
        assert not done[:, :-1].any() and done[:, -1].all()  # one whole episode per world
        # BenchMARL's returns are the sums of the env's rewards over each episode
        torch.testing.assert_close(batch["next", "agents", "episode_reward"][:, -1], reward.sum(1))
        success = RdpeTaskClass.log_info(batch)["collection/info/is_success_at_done"]
        assert success == batch["next", "info", "is_success"][:, -1].float().mean().item()
    last = record.batches[-1]["next", "agents", "episode_reward"][:, -1].mean().item()
    assert math.isclose(experiment.mean_return, last, rel_tol=1e-5)
    for losses in record.losses:
        for key in ("loss_objective", "loss_critic", "loss_entropy"):
            assert torch.isfinite(losses[key]).all(), key
        assert losses["loss_critic"].abs().sum() > 0
    after = _policy_parameters(experiment)
    assert any(not torch.equal(a, b) for a, b in zip(before, after))  # the optimizer moved the policy
    assert all(torch.isfinite(p).all() for p in after)


@pytest.mark.parametrize("algorithm", [IppoConfig, MasacConfig, IqlConfig, QmixConfig],
                         ids=["ippo", "masac", "iql-discrete", "qmix-discrete"])
def test_ippo_masac_iql_and_qmix_run_on_flocking(algorithm):
    record = _Record()
    experiment = _experiment(algorithm, record)
    before = _policy_parameters(experiment)
    experiment.run()
    assert experiment.n_iters_performed == 2 and len(record.losses) == 2
    discrete = algorithm in (IqlConfig, QmixConfig)  # discrete-only: BenchMARL builds the discrete env
    action = record.batches[0]["agents", "action"]
    assert action.dtype == (torch.int64 if discrete else torch.float32)
    assert action.shape == ((ENVS, HORIZON, AGENTS) if discrete else (ENVS, HORIZON, AGENTS, 2))
    assert all(torch.isfinite(v).all() for losses in record.losses for v in losses.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, _policy_parameters(experiment)))
    assert math.isfinite(experiment.mean_return)


def test_evaluation_and_csv_logs_carry_the_task_metrics():
    # render=False: BenchMARL's evaluation video goes through torchvision, whose PyPI build does not load
    # beside the CPU torch wheel of this project's machines (the frame itself is checked above)
    experiment = _experiment(MappoConfig, _Record(), iters=1, evaluation=True, evaluation_interval=ENVS * HORIZON,
                             evaluation_episodes=3, loggers=["csv"], create_json=True, render=False)
    experiment.run()
    folder = Path(experiment.folder_name)
    logged = {p.stem for p in folder.rglob("*.csv")}
    assert {"collection_info_is_success_at_done", "collection_info_distance", "collection_info_alignment",
            "collection_info_contacts", "eval_reward_episode_reward_mean"} <= logged, sorted(logged)
    evaluated = (next(folder.rglob("eval_reward_episode_len_mean.csv"))).read_text().split()
    assert float(evaluated[-1].split(",")[-1]) == HORIZON  # evaluation episodes run to the task's horizon
