"""TemperatureControl: hold a gas at a set-point temperature that changes during the episode."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R
from rdpe_torch.constants import constant

from .core import Evaluation, Task, TaskState, world_uniform
from .observations import temperature

CONTROLS = ("heater.strength", "cooler.k")
T_LOW, T_HIGH = 0.02, 0.3  # the set-point range, (units/s)^2


@dataclass
class TemperatureControl(Task):
    """## Description
    A gas of `num_particles` particles with soft collisions in `[-1, 1]^2`. A heater (a random
    force, Wander, whose strength the agent sets) and a cooler (drag, whose coefficient the
    agent sets) change its temperature `T = <|v|^2>`. The set-point jumps to a new random value
    every `hold_steps` steps; the agent must track it, so the best action depends on the
    set-point and on the temperature now.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the heater strength, mapped onto [0, 3] units/s^2, and the drag
    coefficient, mapped onto [0.1, 3] 1/s.

    ## Observation Space
    `Box(low, high, (4,), float32)`: the temperature, the set-point, their difference (all in
    (units/s)^2) and the fraction of the current hold that has passed.

    ## Rewards
    Per step `-|T - T*| / (T_high - T_low)` (0 at the set-point; the set-point range is [0.02, 0.3]).

    ## Starting State
    Particles uniform in the box with speeds in [0, 0.5]; the first set-point uniform in the range.

    ## Episode End
    No termination; truncation after `max_episode_steps` (200). `info["is_success"]`: the episode's
    mean `|T - T*|` so far is within 10 % of the set-point range.

    ## Arguments
    `num_particles` (48), `max_episode_steps` (200), `hold_steps` (50), `sim_steps` (2).

    `info`: `temperature`, `setpoint`, `error` (`|T - T*|`), `mean_error` (over the episode), `is_success`.
    """

    num_particles: int = 48
    max_episode_steps: int = 200
    sim_steps: int = 2
    hold_steps: int = 50

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (0.0, 0.1), (3.0, 3.0)
        self.action_names = CONTROLS

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        rules = [
            R.Wander(strength=Input(CONTROLS[0], 1.0), frequency=4.0, name="heater"),
            R.Collide(radius=0.04, restitution=1.0),
            R.Drag(k=Input(CONTROLS[1], 1.0), name="cooler"),
            R.SpeedLimit(max=2.0),
            R.BounceWalls(),
        ]
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=rt.Spawn(rt.Box(), speed=(0.0, 0.5)), dt=0.05, seed=seed, world_offset=world_offset,
                          device=device, neighbor_method=self.neighbor_method)

    def observation_bounds(self):
        return [0.0, 0.0, -4.0, 0.0], [4.0, 4.0, 4.0, 1.0]

    def _setpoint(self, sim: Simulation, k: Tensor | int) -> Tensor:
        return T_LOW + (T_HIGH - T_LOW) * world_uniform(sim.state, "TemperatureControl.setpoint", (), k)

    def initial(self, sim: Simulation):
        b = sim.num_worlds
        zero = torch.zeros(b, dtype=torch.int64, device=sim.device)
        none = torch.zeros(b, dtype=sim.scene.dtype, device=sim.device)
        return {"setpoint": self._setpoint(sim, 0).to(sim.scene.dtype), "hold": zero, "changes": zero.clone(),
                "error_sum": none, "evaluations": none.clone()}, None

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        sim.set_inputs(check=False, **{name: params[:, k] for k, name in enumerate(CONTROLS)})
        # the set-point of this step's end: a new one every hold_steps steps
        step = ts["hold"] + 1
        change = step >= self.hold_steps
        changes = ts["changes"] + change.to(torch.int64)
        setpoint = torch.where(change, self._setpoint(sim, changes).to(ts["setpoint"].dtype), ts["setpoint"])
        return {**ts, "setpoint": setpoint, "hold": torch.where(change, 0, step), "changes": changes}

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        t = temperature(sim.state)
        target = ts["setpoint"]
        error = (t - target).abs()
        reward = -error / (T_HIGH - T_LOW)
        obs = torch.stack([t, target, t - target, ts["hold"].to(t.dtype) / self.hold_steps], 1)
        obs = obs.clamp(constant((0.0, 0.0, -4.0, 0.0), t.dtype, sim.device),
                        constant((4.0, 4.0, 4.0, 1.0), t.dtype, sim.device)).to(torch.float32)
        error_sum, count = ts["error_sum"] + error.to(ts["error_sum"].dtype), ts["evaluations"] + 1
        mean_error = error_sum / count
        metrics = {"temperature": t.float(), "setpoint": target.float(), "error": error.float(),
                   "mean_error": mean_error.float()}
        never = torch.zeros(sim.num_worlds, dtype=torch.bool, device=sim.device)
        return Evaluation(obs, reward.float(), never, mean_error < 0.1 * (T_HIGH - T_LOW), metrics,
                          {**ts, "error_sum": error_sum, "evaluations": count})

    def shapes(self, sim: Simulation, ts: TaskState) -> list:
        """A gauge in the top-right corner: the ring's radius is the set-point, the disc's the temperature
        (0.4 units for T = 0.3)."""
        from .core import Shape  # noqa: PLC0415

        corner = torch.tensor([0.55, 0.55], dtype=sim.scene.dtype, device=sim.device).expand(sim.num_worlds, 2)
        scale = 0.4 / T_HIGH
        return [Shape(corner, (temperature(sim.state) * scale).clamp(0.01, 0.45), (255, 170, 60), filled=True),
                Shape(corner, ts["setpoint"] * scale, (80, 220, 120))]

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """A proportional controller: heat when too cold, cool when too hot, around a neutral setting."""
        t = temperature(sim.state)
        e = (ts["setpoint"] - t) / (T_HIGH - T_LOW)
        heat = (0.0 + 3.0 * e).clamp(-1, 1)
        cool = (-0.5 - 3.0 * e).clamp(-1, 1)
        return torch.stack([heat, cool], 1).to(torch.float32)
