"""Sharding worlds over processes (gloo, 2 CPU ranks): a sharded rollout equals the
single-process rollout world by world, and the collectives give the single-process answers."""

from __future__ import annotations

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

import rdpe_torch as rt
from rdpe_envs import FlockSteer, Herding
from rdpe_envs.sharded import make_env, rollout
from rdpe_torch.distributed import WorldShard, close_shard, init_shard, shard_bounds

NUM_WORLDS = 7  # uneven: 4 + 3 worlds on two ranks
STEPS = 30


def _scene(num_worlds: int, world_offset: int) -> rt.Simulation:
    """A small scene with neighbor rules and per-step noise (both depend on the world's seed)."""
    rules = [rt.rules.Separate(radius=0.1, strength=1.0), rt.rules.Cohere(radius=0.3, strength=0.5),
             rt.rules.Wander(strength=0.5), rt.rules.BounceWalls()]
    return rt.Simulation(48, rules, num_worlds=num_worlds, dim=2, spawn=rt.Spawn(rt.Box(), speed=(0.1, 0.3)),
                         dt=0.02, seed=11, world_offset=world_offset)


def _task(name: str):
    return FlockSteer(num_particles=32, max_episode_steps=12) if name == "flock" else Herding(num_particles=32, max_episode_steps=9)


def _single_process() -> dict:
    shard = WorldShard(NUM_WORLDS, 0, 1, torch.device("cpu"), 0, NUM_WORLDS)
    out = {}
    for name in ("flock", "herding"):
        res = rollout(make_env(_task(name), shard), STEPS, shard)
        out[name] = (res.returns, res.episodes, res.final_obs)
    sim = _scene(NUM_WORLDS, 0)
    sim.run(STEPS)
    out["scene"] = (sim.state.pos, sim.state.vel)
    return out


def _worker(rank: int, port: int, path: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
                      WORLD_SIZE="2")
    torch.set_num_threads(1)
    shard = init_shard(NUM_WORLDS, backend="gloo")
    out = {"bounds": (shard.start, shard.stop)}
    for name in ("flock", "herding"):
        res = rollout(make_env(_task(name), shard), STEPS, shard)
        out[name] = (shard.gather(res.returns), shard.gather(res.episodes), shard.gather(res.final_obs))
        out[name + "_sum"] = shard.sum(res.returns)
        out[name + "_mean"] = shard.mean(res.returns)
        out[name + "_max"] = shard.max(res.final_obs)
        out[name + "_min"] = shard.min(res.final_obs)
    sim = _scene(shard.num_local, shard.start)
    sim.run(STEPS)
    out["scene"] = (shard.gather(sim.state.pos), shard.gather(sim.state.vel))
    out["alive"] = shard.gather(sim.state.pos[:, :, 0] > 0)  # bool travels as uint8 and back
    out["ranks"] = shard.per_rank(torch.tensor([rank, 10 * rank]))
    shard.barrier()
    torch.save(out, f"{path}.{rank}")
    close_shard()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("dist") / "out")
    mp.start_processes(_worker, args=(_free_port(), path), nprocs=2, start_method="spawn")
    return [torch.load(f"{path}.{r}") for r in range(2)]


def test_shard_bounds_cover_every_world_once():
    for b in (2, 7, 64, 1001):
        for w in (1, 2, 3, 8):
            if b < w:
                continue
            bounds = [shard_bounds(b, w, r) for r in range(w)]
            assert bounds[0][0] == 0 and bounds[-1][1] == b
            assert all(bounds[r][1] == bounds[r + 1][0] for r in range(w - 1))
            sizes = [stop - start for start, stop in bounds]
            assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1
    with pytest.raises(ValueError, match="num_worlds"):
        shard_bounds(1, 2, 0)
    with pytest.raises(ValueError, match="rank"):
        shard_bounds(4, 2, 2)


def test_world_offset_gives_the_same_worlds():
    whole = _scene(5, 0)
    part = _scene(2, 3)
    whole.run(10)
    part.run(10)
    assert torch.equal(whole.state.pos[3:], part.state.pos)
    with pytest.raises(ValueError, match="world_offset"):
        _scene(2, -1)


def test_sharded_rollout_equals_single_process_world_by_world(sharded):
    single = _single_process()
    assert [r["bounds"] for r in sharded] == [(0, 4), (4, 7)]
    for rank_out in sharded:  # every rank holds the gathered result
        for name in ("flock", "herding", "scene"):
            for got, want in zip(rank_out[name], single[name]):
                assert torch.equal(got, want), name
    returns, episodes, _ = single["flock"]
    assert (episodes == STEPS // 12).all()  # resets happened inside the rollout
    assert returns.std() > 0  # the worlds differ: the comparison is world by world


def test_collectives(sharded):
    single = _single_process()
    for name in ("flock", "herding"):
        returns, _, final_obs = single[name]
        for rank_out in sharded:
            torch.testing.assert_close(rank_out[name + "_sum"], returns.sum(0), rtol=1e-12, atol=0)
            torch.testing.assert_close(rank_out[name + "_mean"], returns.mean(0), rtol=1e-12, atol=0)
            assert torch.equal(rank_out[name + "_max"], final_obs.amax(0))
            assert torch.equal(rank_out[name + "_min"], final_obs.amin(0))
    pos = single["scene"][0]
    for rank_out in sharded:
        assert torch.equal(rank_out["alive"], pos[:, :, 0] > 0)
        assert torch.equal(rank_out["ranks"], torch.tensor([[0, 0], [1, 10]]))


def test_single_process_shard_and_bad_input():
    shard = init_shard(3)
    assert (shard.rank, shard.world_size, shard.start, shard.stop) == (0, 1, 0, 3)
    x = torch.arange(6.0).reshape(3, 2)
    assert torch.equal(shard.gather(x), x) and torch.equal(shard.sum(x), x.sum(0))
    assert torch.equal(shard.local(x), x)
    with pytest.raises(ValueError, match="3 rows"):
        shard.gather(torch.zeros(2))
    with pytest.raises(TypeError, match="values"):
        shard.sum([1.0, 2.0])


def test_distributed_rollout_example_under_torchrun():
    """The example as users start it: torchrun with 2 gloo ranks, checked against one process on rank 0."""
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "examples" / "distributed_rollout.py"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(example),
           "--worlds", "6", "--steps", "12", "--check"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "equals the sharded one world by world: True" in out.stdout
