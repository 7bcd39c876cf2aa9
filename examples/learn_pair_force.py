"""Learn a Lennard-Jones-like pair force from simulated trajectories.

A 2D Lennard-Jones gas (shifted-force, the smooth variant) is simulated; an MLP pair force
(LearnedPairForce, radial, reading only the distance) is fitted so that one step of the model
reproduces the observed velocity changes (force matching, frames batched as worlds). The
learned force law is then compared with the true one on held-out distances.

Run: python examples/learn_pair_force.py [--smoke]
"""

import argparse

import torch
from torch import nn

import rdpe_torch as rt
from rdpe_torch import rules as R

SIGMA, EPS, CUTOFF = 0.05, 0.1, 0.125


def true_force(d: torch.Tensor) -> torch.Tensor:
    """Shifted-force LJ magnitude along x_j - x_i (positive attracts), as the simulation applies it."""
    def f(r):
        s6 = (SIGMA / r) ** 6
        return 24 * EPS / r * (2 * s6 * s6 - s6)
    return -(f(d) - f(torch.tensor(CUTOFF, dtype=d.dtype)))


N = 100


def gas(num_worlds: int, seed: int, rules) -> rt.Simulation:
    return rt.Simulation(N, rules, num_worlds=num_worlds, dim=2, bounds=(0.0, 0.8),
                         spawn=rt.Spawn(rt.Lattice(jitter=0.2), speed=(0.1, 0.4)), dt=0.002,
                         dtype=torch.float64, seed=seed)


class ForceLaw(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(1, 32), nn.SiLU(), nn.Linear(32, 32), nn.SiLU(), nn.Linear(32, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = features[..., :1] / SIGMA  # distance in units of sigma
        return 10.0 * self.net(x) / x ** 7  # the steep scale of a van der Waals force; the MLP learns the shape


def main(iterations: int, frames: int, batch: int = 12) -> None:
    truth = [R.LennardJones(epsilon=EPS, sigma=SIGMA, cutoff=CUTOFF, mode="force_shift"), R.WrapWalls()]
    data = gas(4, 0, truth).trajectory(frames, fields=("pos", "vel"))
    pos = data["pos"][:-1].reshape(-1, N, 2)  # every (frame, world) pair is a training sample
    vel = data["vel"][:-1].reshape(-1, N, 2)
    target = (data["vel"][1:].reshape(-1, N, 2) - vel) / 0.002  # observed accelerations
    scale = target.square().mean()

    model = ForceLaw().double()
    learned = R.LearnedPairForce(model, radius=CUTOFF, inputs="distance", smooth=True)
    sim = gas(batch, 0, [learned, R.WrapWalls()])  # a batch of samples = the worlds of one simulation
    module = rt.SimModule(sim)
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations)
    pick = torch.Generator().manual_seed(0)
    for it in range(iterations):
        idx = torch.randint(0, pos.shape[0], (batch,), generator=pick)
        start = sim.state.replace(pos=pos[idx], vel=vel[idx])
        opt.zero_grad()
        out = module(start, steps=1)
        loss = ((out.vel - vel[idx]) / 0.002 - target[idx]).square().mean() / scale
        loss.backward()
        opt.step()
        schedule.step()
        if it % 100 == 0 or it == iterations - 1:
            print(f"iteration {it:4d}  relative force-matching loss {loss.item():.3e}", flush=True)

    d = torch.linspace(1.0 * SIGMA, 0.98 * CUTOFF, 200, dtype=torch.float64)  # held-out distances
    with torch.no_grad():
        window = (1 - (d / CUTOFF) ** 2) ** 2
        got = model(d[:, None]).squeeze(-1) * window
    want = true_force(d)
    err = ((got - want).norm() / want.norm()).item()
    print(f"force law on {d.numel()} held-out distances in [{SIGMA:.3f}, {0.98 * CUTOFF:.3f}]: relative L2 error {err:.3%}")
    for r in (1.0, 1.12, 1.5, 2.0, 2.4):
        x = torch.tensor([r * SIGMA], dtype=torch.float64)
        with torch.no_grad():
            g = (model(x[:, None]).squeeze(-1) * (1 - (x / CUTOFF) ** 2) ** 2).item()
        print(f"  d = {r:4.2f} sigma: true {true_force(x).item():+10.3f}  learned {g:+10.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    smoke = parser.parse_args().smoke
    main(5 if smoke else 800, 4 if smoke else 30)
