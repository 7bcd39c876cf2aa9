"""Checkpoints: a simulation's state written to a file and resumed bit for bit.

``sim.save(path)`` writes what a run depends on besides its rules: the state (positions,
velocities, channels, fields, and the per-world time, step and seed that drive every random
stream), the inputs, the diagnostics and the energy watch. The file holds only tensors, numbers,
strings, lists and dicts, so ``torch.load(path, weights_only=True)`` reads it (no pickled code:
rules holding lambdas need not pickle). ``sim.load(path)`` resumes a simulation *of the same
scene* (build it as the saved one was built, then load): stepping on gives the same bits as the
saved simulation would have. A file of another scene (other sizes, channels, fields, rules, dt
or integrator) is refused with a ``ValueError`` saying what differs.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import torch

from .state import PARTICLE_FIELDS, WORLD_FIELDS, ParticleState

if TYPE_CHECKING:
    from .simulation import Simulation

FORMAT = "rdpe_torch.checkpoint"
VERSION = 2


def fingerprint(sim: "Simulation") -> dict[str, Any]:
    """What a checkpoint must match to be resumed by ``sim``: plain numbers and strings."""
    scene = sim.scene
    return {
        "num_worlds": scene.num_worlds,
        "num_particles": scene.num_particles,
        "dim": scene.dim,
        "dtype": str(scene.dtype),
        "lower": [float(v) for v in scene.lower],
        "upper": [float(v) for v in scene.upper],
        "periodic": [bool(v) for v in scene.periodic],
        "num_types": scene.num_types,
        "channels": {name: [spec.kind, spec.components, spec.default, spec.role]
                     for name, spec in sorted(scene.channels.items())},
        "fields": sorted(scene.fields),
        "rules": [type(r).__name__ + (f"({r.name})" if r.name else "") for r in sim.rules],
        "dt": sim.dt,
        "substeps": sim.substeps,
        "integrator": sim.integrator,
        "world_offset": sim.world_offset,
    }


def save(sim: "Simulation", path: str | os.PathLike) -> None:
    """Write ``sim``'s checkpoint to ``path`` (CPU tensors; see the module)."""
    cpu = lambda t: t.detach().to("cpu")  # noqa: E731
    data = {
        "format": FORMAT,
        "version": VERSION,
        "scene": fingerprint(sim),
        "state": {name: cpu(value) for name, value in sim.state.tensors().items()},
        "inputs": {name: cpu(value) for name, value in sim.inputs.items()},
        "diagnostics": {name: cpu(value) for name, value in sim.diagnostics.items()},
        "energy_watch": sim.energy_watch.state_dict(),
    }
    torch.save(data, path)


def _differences(mine: dict, theirs: dict) -> list[str]:
    out = []
    for key in sorted(set(mine) | set(theirs)):
        if mine.get(key) != theirs.get(key):
            out.append(f"{key}: {theirs.get(key)!r} in the file, {mine.get(key)!r} here")
    return out


def load(sim: "Simulation", path: str | os.PathLike) -> "Simulation":
    """Resume ``sim`` from the checkpoint at ``path`` (read with ``weights_only=True``); returns ``sim``."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"load: {os.fspath(path)!r} is not an rdpe_torch checkpoint (write one with sim.save)")
    if data.get("version") != VERSION:
        raise ValueError(f"load: checkpoint version {data.get('version')!r}; this rdpe_torch reads version {VERSION}")
    diff = _differences(fingerprint(sim), data["scene"])
    if diff:
        raise ValueError(f"load: {os.fspath(path)!r} is a checkpoint of another scene ({'; '.join(diff)})")
    device = sim.device
    saved = {name: value.to(device) for name, value in data["state"].items()}
    kw: dict[str, Any] = {name: saved.get(name) for name in PARTICLE_FIELDS + WORLD_FIELDS}
    kw["channels"] = {k[len("channels."):]: v for k, v in saved.items() if k.startswith("channels.")}
    kw["fields"] = {k[len("fields."):]: v for k, v in saved.items() if k.startswith("fields.")}
    sim.set_state(ParticleState(**kw))  # checked against the scene's fields, shapes and dtypes
    if set(data["inputs"]) != set(sim.inputs):
        raise ValueError(f"load: the file has inputs {sorted(data['inputs'])}, the scene {sorted(sim.inputs)}")
    sim.inputs = {name: value.to(device) for name, value in data["inputs"].items()}
    sim.diagnostics = {name: value.to(device) for name, value in data["diagnostics"].items()}
    sim.energy_watch.load_state_dict(data["energy_watch"], device)
    sim.carried_acceleration = None
    return sim
