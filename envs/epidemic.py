"""EpidemicContainment: recurring outbreaks (SIRS with imported cases), contained by costly
distancing and speed restrictions."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R

from .core import Evaluation, Task, TaskState
from .observations import type_fractions

CONTROLS = ("distancing.strength", "speed.max")


@dataclass
class EpidemicContainment(Task):
    """## Description
    An SIRS epidemic among `num_particles` wandering people in `[-1, 1]^2`: susceptible
    particles (type 0) catch the infection on contact (within 0.06) with infected ones (type 1),
    who recover (type 2) at `recovery_rate`/s and lose immunity at `waning_rate`/s. Cases are
    also imported: any susceptible person falls ill spontaneously at `import_rate`/s, so
    outbreaks start at random times. The agent sets social distancing (the strength of Separate)
    and a speed limit; both cost every step. Restricting all the time is expensive and never
    restricting lets outbreaks run: the policy must react to the infection.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the Separate strength (radius 0.06), mapped onto [0, 3], and the
    top speed, mapped onto [0.05, 0.5] units/s.

    ## Observation Space
    `Box(0, 1, (6,), float32)`: the S, I, R fractions, an alarm level `min(1, 20 * infected
    fraction)` now and one env step earlier (it resolves small outbreaks: one case in 100 reads
    0.2), and the current restriction (the cost term below, in [0, 1]).

    ## Rewards
    Per step: `-infection_weight * infected_fraction - new_case_weight * new_cases -
    action_cost * restriction`, with `new_cases` the drop of the susceptible fraction in the step
    (the step's infections, net of lost immunity; at least 0) and `restriction = (separation / 3 +
    (0.5 - speed) / 0.45) / 2` in [0, 1]. The best return is 0; nothing cuts it off.

    ## Starting State
    Uniform positions, speeds in [0.05, 0.2]; `initial_infected` particles (4) infected.

    ## Episode End
    No termination (imports keep the epidemic going); truncation after `max_episode_steps` (100,
    4 simulation steps of 0.1 s each: 40 s). `info["is_success"]`: the episode's mean cost per
    step so far (the negated reward, averaged over the steps taken) is at most `success_cost`
    (0.35: a return of at least -35 over the 100 steps), which needs both few infections and
    little restriction (the random, zero and best constant policies rarely meet it, the scripted
    one mostly does; see benchmarks/ENV_BASELINES.md).

    ## Arguments
    `num_particles` (100), `max_episode_steps` (100), `action_cost` (1.0), `infection_weight` (6.0),
    `new_case_weight` (20.0), `import_rate` (0.0003), `recovery_rate` (0.3), `waning_rate` (0.05),
    `initial_infected` (4), `success_cost` (0.35), `sim_steps` (4).

    `info`: `susceptible`, `infected`, `recovered` (fractions), `restriction`, `mean_cost` (the
    episode's mean cost per step so far), `is_success`.
    """

    num_particles: int = 100
    max_episode_steps: int = 100
    sim_steps: int = 4
    action_cost: float = 1.0
    infection_weight: float = 6.0
    new_case_weight: float = 20.0
    import_rate: float = 0.0003
    recovery_rate: float = 0.3
    waning_rate: float = 0.05
    initial_infected: int = 4
    success_cost: float = 0.35

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (0.0, 0.05), (3.0, 0.5)
        self.action_names = CONTROLS

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        infected = min(self.initial_infected, self.num_particles)
        rules = [
            R.Convert(from_type=0, to_type=1, trigger_type=1, radius=0.06, rate=3.0),
            R.Convert(from_type=0, to_type=1, rate=self.import_rate),
            R.Convert(from_type=1, to_type=2, rate=self.recovery_rate),
            R.Convert(from_type=2, to_type=0, rate=self.waning_rate),
            R.Separate(radius=0.06, strength=Input(CONTROLS[0], 0.0), name="distancing"),
            R.Wander(strength=1.0, frequency=2.0),
            R.Drag(k=0.5),
            R.SpeedLimit(max=Input(CONTROLS[1], 0.5), name="speed"),
            R.BounceWalls(),
        ]
        spawn = rt.Spawn(rt.Box(), speed=(0.05, 0.2), types=[self.num_particles - infected, infected, 0])
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=spawn, dt=0.1, seed=seed, world_offset=world_offset, device=device,
                          neighbor_method=self.neighbor_method, num_types=3)

    def observation_bounds(self):
        return [0.0] * 6, [1.0] * 6

    def initial(self, sim: Simulation):
        b = sim.num_worlds
        zero = torch.zeros(b, dtype=sim.scene.dtype, device=sim.device)
        # steps = -1: the evaluation that follows a reset is not a step (its cost is not counted)
        return {"infected": zero, "susceptible": type_fractions(sim.state, 3)[:, 0], "cost_sum": zero.clone(),
                "steps": torch.full((b,), -1, dtype=torch.int64, device=sim.device)}, None

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        sim.set_inputs(check=False, **{name: params[:, k] for k, name in enumerate(CONTROLS)})
        return ts

    def restriction(self, params: Tensor) -> Tensor:
        """``[B]`` in [0, 1]: 0 = no distancing and the top speed, 1 = full distancing at 0.05."""
        return ((params[:, 0] / 3.0 + (0.5 - params[:, 1]) / 0.45) / 2).clamp(0, 1)

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        fractions = type_fractions(sim.state, 3)
        infected = fractions[:, 1]
        restriction = self.restriction(params).to(fractions.dtype)
        new_cases = (ts["susceptible"] - fractions[:, 0]).clamp(min=0)
        reward = -self.infection_weight * infected - self.new_case_weight * new_cases - self.action_cost * restriction
        alarm = (20.0 * infected).clamp(max=1.0)
        obs = torch.cat([fractions, alarm[:, None], (20.0 * ts["infected"]).clamp(max=1.0)[:, None],
                         restriction[:, None]], 1).clamp(0, 1).to(torch.float32)
        counted = ts["steps"] >= 0
        cost_sum = ts["cost_sum"] + torch.where(counted, -reward, 0.0).to(ts["cost_sum"].dtype)
        steps = ts["steps"] + 1
        mean_cost = cost_sum / steps.clamp(min=1).to(cost_sum.dtype)
        metrics = {"susceptible": fractions[:, 0].float(), "infected": infected.float(),
                   "recovered": fractions[:, 2].float(), "restriction": restriction.float(),
                   "mean_cost": mean_cost.float()}
        never = torch.zeros(sim.num_worlds, dtype=torch.bool, device=sim.device)
        return Evaluation(obs, reward.to(torch.float32), never, mean_cost <= self.success_cost, metrics,
                          {"infected": infected, "susceptible": fractions[:, 0], "cost_sum": cost_sum,
                           "steps": steps})

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """The slowest speed (no distancing) while anyone is infected, no restriction otherwise."""
        infected = type_fractions(sim.state, 3)[:, 1]
        lock = (infected > 0.0)[:, None]
        return torch.where(lock, torch.tensor([-1.0, -1.0], device=sim.device),
                           torch.tensor([-1.0, 1.0], device=sim.device)).to(torch.float32)
