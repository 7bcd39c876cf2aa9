"""Particles that carry state and talk: an Agent state machine, events, and inbox messages.

Foragers wander (state 0) until a neighbor tells them about food (a message through the inbox);
then they seek it (state 1) for a while and tell their own neighbors, and rest (state 2) when
tired. Runs on the CPU in seconds; ``--smoke`` takes a few steps.

    python examples/agents_and_messages.py
"""

from __future__ import annotations

import sys

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R

WANDER, SEEK, REST = 0, 1, 2
FOOD = (0.6, 0.6)


def scene(n: int = 400, seed: int = 0) -> rt.Simulation:
    def near_food(ctx):
        return (ctx.state.pos - torch.tensor(FOOD, dtype=ctx.dtype, device=ctx.device)).norm(dim=-1) < 0.2

    seek = R.Seek(target=FOOD, max_speed=0.6, max_force=2.0)
    states = [
        R.AgentState(WANDER, "wander").on_enter(R.Set("color", (0.3, 0.5, 1.0, 1.0)))
        .transition(SEEK, lambda c: c.state.channels["inbox"] > 0.5)      # told about food
        .transition(SEEK, near_food, priority=1),                         # or found it
        R.AgentState(SEEK, "seek").on_enter(R.Set("color", (1.0, 0.4, 0.2, 1.0))).on_update([seek, R.Add("tired", 0.4, per_second=True)])
        .transition(REST, lambda c: c.value("tired") > 1.0),
        R.AgentState(REST, "rest").on_enter(R.Set("color", (0.5, 0.5, 0.5, 1.0))).on_update(R.Decay("tired", rate=0.2))
        .transition(WANDER, lambda c: c.value("tired") < 0.2),
    ]
    rules = [
        # seekers broadcast: each neighbor within 0.15 of a seeker receives 0.3 (read next step): two are convincing
        R.Send("inbox", lambda p: (p.other("state") == SEEK) * 0.3, radius=0.15),
        R.Agent("state", "prev_state", "timer", states),
        R.Wander(strength=1.0, frequency=2.0),
        R.Separate(radius=0.04, strength=2.0),
        R.Drag(k=1.0),
        R.SpeedLimit(max=0.6),
        R.BounceWalls(),
    ]
    channels = {"state": rt.Channel("int"), "prev_state": rt.Channel("int"), "timer": 0, "tired": 0, "inbox": 0,
                "color": R.looks.COLOR}
    return rt.Simulation(n, rules, dim=2, bounds=1.0, channels=channels, spawn=rt.Spawn(speed=(0.1, 0.3)), seed=seed)


def main(steps: int = 600) -> None:
    sim = scene()
    for k in range(0, steps, 100):
        sim.run(min(100, steps - k))
        counts = torch.bincount(sim.state.channels["state"][0].long(), minlength=3).tolist()
        print(f"t = {float(sim.time[0]):5.2f} s: wandering {counts[0]:3d}, seeking {counts[1]:3d}, resting {counts[2]:3d}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(5 if "--smoke" in sys.argv else 600)
