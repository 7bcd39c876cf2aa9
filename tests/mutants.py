"""Mutation check: deliberate breakages of the engine, each of which the tests must catch.

Every mutant is one textual change to a copy of the tree (forces zeroed, a sign flipped, a
radius test off, a neighbor dropped, a gradient detached, a slot refilled in the step it died,
an inbox kept, ...) with the test files that should catch it. The check cannot be fooled by a
test that fails anyway:

1. the **baseline**: the union of the chosen mutants' test files runs once on an unmodified copy
   of the tree; the tests that pass there are the only ones that may kill a mutant (the others
   are listed and deselected);
2. each mutant: its own test files run on a mutated copy, with ``-x`` (stopping at the first
   failure); it is *killed* only by a failing test that passed in the baseline.

Not part of the test suite; run it by hand, in one process (``OMP_NUM_THREADS=1`` is set for the
runs):

    python tests/mutants.py            # every mutant; prints the kill rate and each killing test
    python tests/mutants.py --only 3 7 # some of them
    python tests/mutants.py --list
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclass(frozen=True)
class Mutant:
    what: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...] = ()
    """The test files (relative to the root) that should catch it."""


MUTANTS = [
    Mutant("Separate's force zeroed", "rdpe_torch/rules/flocking.py",
           'ctx.accelerate(-ctx.sums()["away"] * ctx.scalar(self.strength))',
           'ctx.accelerate(0 * ctx.sums()["away"] * ctx.scalar(self.strength))',
           tests=('tests/test_rules.py',)),
    Mutant("Cohere's sign flipped", "rdpe_torch/rules/flocking.py",
           "ctx.accelerate(cohesion(ctx.sums(), ctx, self.radius, 1e-6, self.smooth) * ctx.scalar(self.strength))",
           "ctx.accelerate(-cohesion(ctx.sums(), ctx, self.radius, 1e-6, self.smooth) * ctx.scalar(self.strength))",
           tests=('tests/test_rules.py',)),
    Mutant("InteractionMatrix's force zeroed", "rdpe_torch/rules/interactions.py",
           'ctx.accelerate(ctx.sums()["force"])', 'ctx.accelerate(0 * ctx.sums()["force"])',
           tests=('tests/test_rules.py',)),
    Mutant("a potential's derived force flipped", "rdpe_torch/pairwise/potentials.py",
           "        return p.unit * slope", "        return -p.unit * slope",
           tests=('tests/test_potentials.py', 'tests/test_rules.py')),
    Mutant("the dual quotient rule loses its second term", "rdpe_torch/expr/dual.py",
           "return Dual(q, sub(div(s, self.value), mul(div(q, self.value), self.slope)))",
           "return Dual(q, div(s, self.value))",
           tests=('tests/test_potentials.py', 'tests/test_rules.py')),
    Mutant("the radius test 1% short", "rdpe_torch/pairwise/terms.py",
           "keep = (pair.dist2 if dist2 is None else dist2) < radius * radius",
           "keep = (pair.dist2 if dist2 is None else dist2) < 0.98 * radius * radius",
           tests=('tests/test_rules.py', 'tests/test_backends.py')),
    Mutant("a row of neighbor cells dropped", "rdpe_torch/spatial/pairs.py",
           "    return [tuple(reversed(c)) for c in itertools.product(*reversed(per_axis))]",
           "    return [tuple(reversed(c)) for c in itertools.product(*reversed(per_axis))][:-1]",
           tests=('tests/test_spatial.py',)),
    Mutant("edge lists not mirrored (each pair seen from one side)", "rdpe_torch/pairwise/backends.py",
           "        first, second = torch.cat([first, second]), torch.cat([second, first])\n"
           "        disp, dist2 = torch.cat([disp, -disp]), torch.cat([dist2, dist2])",
           "        pass",
           tests=('tests/test_rules.py', 'tests/test_backends.py')),
    Mutant("distances detached from the gradient", "rdpe_torch/pairwise/torch_pairs.py",
           'return self._lazy("dist", lambda: pair_distance(self.dist2))',
           'return self._lazy("dist", lambda: pair_distance(self.dist2).detach())',
           tests=('tests/test_module.py', 'tests/test_rules.py')),
    Mutant("particles never move", "rdpe_torch/program.py",
           "changes.pos = torch.where(moving, state.pos + changes.vel * dt, state.pos)",
           "changes.pos = torch.where(moving, state.pos + 0 * changes.vel * dt, state.pos)",
           tests=('tests/test_rules.py',)),
    Mutant("the step counter advances by two", "rdpe_torch/program.py",
           '"step": state.step + 1}', '"step": state.step + 2}',
           tests=('tests/test_simulation.py', 'tests/test_rules_events.py')),
    Mutant("Verlet's last half kick missing", "rdpe_torch/program.py",
           "vel = torch.where(mid.alive_mask()[..., None], mid.vel + accel * (dt / 2), mid.vel)",
           "vel = mid.vel",
           tests=('tests/test_simulation.py', 'tests/test_rules_bonds.py')),
    Mutant("the minimum image rounds down", "rdpe_torch/spatial/geometry.py",
           "return d - length * floor(d / length + 0.5)", "return d - length * floor(d / length)",
           tests=('tests/test_spatial.py',)),
    Mutant("drag at half its rate", "rdpe_torch/rules/physics.py",
           "factor = math.exp(-k * ctx.dt) if not isinstance(k, Tensor) else torch.exp(-k * ctx.dt)",
           "factor = math.exp(-k * ctx.dt / 2) if not isinstance(k, Tensor) else torch.exp(-k * ctx.dt / 2)",
           tests=('tests/test_rules.py',)),
    Mutant("Typed acts on every particle", "rdpe_torch/rules/types.py",
           "        self.rule.apply(child)\n        ctx.merge(child, mask)",
           "        self.rule.apply(child)\n        ctx.merge(child, torch.ones_like(mask))",
           tests=('tests/test_rules.py',)),
    Mutant("worlds share one random stream", "rdpe_torch/random.py",
           "bits = mix32(keys[:, None] ^ mix32(index * _GOLDEN))",
           "bits = mix32(keys[:1, None] ^ mix32(index * _GOLDEN)).expand(keys.shape[0], -1)",
           tests=('tests/test_simulation.py', 'tests/test_rules.py')),
    Mutant("the generated kernel adds where it subtracts", "rdpe_torch/expr/triton.py",
           '_BINARY = {"add": "+", "sub": "-",', '_BINARY = {"add": "+", "sub": "+",',
           tests=('tests/test_backends.py',)),
    Mutant("the fused backward halves its gradients", "rdpe_torch/pairwise/fused.py",
           "            out[5 + i] = g", "            out[5 + i] = 0.5 * g",
           tests=('tests/test_backends.py',)),
    Mutant("nearest ties go to the largest index", "rdpe_torch/pairwise/torch_pairs.py",
           "torch.where(at_best, col, none), \"amin\"", "torch.where(at_best, -col, none), \"amin\"",
           tests=('tests/test_spatial.py', 'tests/test_backends.py')),
    Mutant("bounces ignore the restitution", "rdpe_torch/rules/boundaries.py",
           "factor = sign * torch.pow(restitution, reflections)",
           "factor = sign * torch.pow(torch.ones_like(reflections), reflections)",
           tests=('tests/test_rules.py',)),
    Mutant("dense lists keep slots beyond the radius", "rdpe_torch/pairwise/torch_pairs.py",
           "keep = valid & term_mask(term, raw, params)", "keep = valid | term_mask(term, raw, params)",
           tests=('tests/test_backends.py', 'tests/test_rules.py')),
    # ---- slot life, lifecycles, bonds, messages, signals, looks, events, state machines, per-world
    # parameters, checkpoints and the environments' autoreset (issue 25)
    Mutant("a slot that died is refilled in the same step", "rdpe_torch/rules/slots.py",
           "return free if ctx.changes.died is None else free & ~ctx.changes.died", "return free",
           tests=("tests/test_slots.py",)),
    Mutant("a dead slot's bonds cleared on its own side only", "rdpe_torch/rules/slots.py",
           "cleared = points | slots[..., None]", "cleared = slots[..., None]", tests=("tests/test_slots.py",)),
    Mutant("a revived slot keeps its predecessor's channels", "rdpe_torch/rules/slots.py",
           'if name not in state.channels or spec.role == "partners":', "if True:", tests=("tests/test_slots.py",)),
    Mutant("a step's deaths forget the earlier rules' deaths", "rdpe_torch/rules/slots.py",
           "changes.died = gone if before is None else before | gone", "changes.died = gone",
           tests=("tests/test_invariants.py",)),
    Mutant("partner indices beyond the pool accepted", "rdpe_torch/rules/slots.py",
           "bad = (value < NO_PARTNER) | (value >= n)", "bad = value < NO_PARTNER", tests=("tests/test_slots.py",)),
    Mutant("a Burst refills slots that died in its step", "rdpe_torch/rules/lifecycle.py",
           "        dead = free_slots(ctx)\n", "        dead = ~ctx.alive()\n", tests=("tests/test_slots.py",)),
    Mutant("Lifetime twice as long", "rdpe_torch/rules/lifecycle.py",
           'ctx.value("age") > ctx.scalar(self.seconds, 2)', 'ctx.value("age") > 2 * ctx.scalar(self.seconds, 2)',
           tests=("tests/test_rules_events.py", "tests/test_rules.py")),
    Mutant("the Emitter at half its rate", "rdpe_torch/rules/lifecycle.py",
           "wanted = ctx.scalar(self.rate, 2) * ctx.dt", "wanted = ctx.scalar(self.rate, 2) * ctx.dt * 0.5",
           tests=("tests/test_rules.py", "tests/test_rules_lifecycles.py")),
    Mutant("sub-emitter children go to the wrong parents", "rdpe_torch/rules/lifecycles.py",
           'torch.div(slot_rank, self.count, rounding_mode="floor")', "torch.remainder(slot_rank, self.count)",
           tests=("tests/test_rules_lifecycles.py",)),
    Mutant("sub-emitter children inherit no velocity", "rdpe_torch/rules/lifecycles.py",
           "new_vel = vel * ctx.scalar(self.inherit_velocity)", "new_vel = vel * 0 * ctx.scalar(self.inherit_velocity)",
           tests=("tests/test_rules_lifecycles.py",)),
    Mutant("OnSpawn fires on deaths", "rdpe_torch/rules/events.py", "return born(ctx)", "return died(ctx)",
           tests=("tests/test_rules_events.py", "tests/test_slots.py")),
    Mutant("Maybe never fires", "rdpe_torch/rules/events.py",
           "stream=7) < ctx.scalar(self.probability, 2)", "stream=7) < 0.0 * ctx.scalar(self.probability, 2)",
           tests=("tests/test_rules_events.py",)),
    Mutant("an Agent's timer never restarts", "rdpe_torch/rules/agents.py",
           "ctx.set(self.timer, torch.where(changed, torch.zeros((), dtype=timer.dtype, device=timer.device), timer))",
           "ctx.set(self.timer, timer)", tests=("tests/test_rules_events.py",)),
    Mutant("bonds break on one side only", "rdpe_torch/rules/bonds.py",
           "broken = broken | _mirrored(index, active, broken)", "broken = broken", tests=("tests/test_slots.py",)),
    Mutant("Bond does not wait for a mutual choice", "rdpe_torch/rules/bonds.py",
           "mutual = picks & (picked[at] == reverse).reshape(picks.shape)", "mutual = picks",
           tests=("tests/test_rules_bonds.py",)),
    Mutant("Bond bonds with a particle that died this step", "rdpe_torch/rules/bonds.py",
           "cand = p.mask & ~already & alive[..., None] & p.gather(alive)", "cand = p.mask & ~already",
           tests=("tests/test_slots.py",)),
    Mutant("spring damping dropped", "rdpe_torch/rules/bonds.py",
           "damp = (unit * (rel * damping)[..., None]).sum(2)", "damp = 0 * (unit * (rel * damping)[..., None]).sum(2)",
           tests=("tests/test_rules_bonds.py",)),
    Mutant("Send doubles its messages", "rdpe_torch/rules/messages.py",
           "            new = base + received\n", "            new = base + 2 * received\n",
           tests=("tests/test_rules_messages.py",)),
    Mutant("an inbox keeps last step's messages", "rdpe_torch/rules/context.py",
           'if spec is not None and spec.role == "inbox":', "if False:", tests=("tests/test_slots.py",)),
    Mutant("Receive ignores keep", "rdpe_torch/rules/messages.py",
           "write_alive(ctx, self.target, ctx.scalar(self.keep, 2) * value + ctx.scalar(self.gain, 2) * inbox)",
           "write_alive(ctx, self.target, value + ctx.scalar(self.gain, 2) * inbox)",
           tests=("tests/test_rules_messages.py",)),
    Mutant("Absorb credits one target per absorber", "rdpe_torch/rules/messages.py",
           "source.reshape(-1), accumulate=True)", "source.reshape(-1), accumulate=False)",
           tests=("tests/test_slots.py", "tests/test_rules_messages.py")),
    Mutant("Grow has no upper bound", "rdpe_torch/rules/signals.py",
           "write_alive(ctx, self.channel, torch.minimum(torch.maximum(grown, lo), hi))",
           "write_alive(ctx, self.channel, torch.maximum(grown, lo))", tests=("tests/test_rules_signals.py",)),
    Mutant("Threshold's outputs swapped", "rdpe_torch/rules/signals.py",
           "write_alive(ctx, self.output, torch.where(on, above, below))",
           "write_alive(ctx, self.output, torch.where(on, below, above))", tests=("tests/test_rules_signals.py",)),
    Mutant("Copy into an int channel through float32", "rdpe_torch/rules/signals.py",
           "out = x.to(torch.int64) * int(scale) + int(offset)", "out = x.to(torch.float32) * int(scale) + int(offset)",
           tests=("tests/test_slots.py",)),
    Mutant("Add to an int channel through float32", "rdpe_torch/rules/actions.py",
           "total = like.to(torch.int64) + amount.to(torch.int64)",
           "total = like.to(torch.float32) + amount.to(torch.float32)", tests=("tests/test_slots.py",)),
    Mutant("NaN written into an int channel unnoticed", "rdpe_torch/rules/context.py",
           "bad = ~torch.isfinite(wide) | (wide < low) | (wide >= high + 1.0)",
           "bad = (wide < low) | (wide >= high + 1.0)", tests=("tests/test_slots.py",)),
    Mutant("FadeOut at half speed", "rdpe_torch/rules/looks.py",
           'alpha = _clamp01(1 - ctx.value("age") / ctx.scalar(self.duration, 2))',
           'alpha = _clamp01(1 - 0.5 * ctx.value("age") / ctx.scalar(self.duration, 2))',
           tests=("tests/test_rules_looks.py",)),
    Mutant("ColorOverLife runs backwards", "rdpe_torch/rules/looks.py",
           "_mix_color(ctx, self.start, self.end, t)", "_mix_color(ctx, self.end, self.start, t)",
           tests=("tests/test_rules_looks.py",)),
    Mutant("every world takes world 0's parameters", "rdpe_torch/rules/checks.py",
           "return value.reshape(value.shape[0], *([1] * (ndim - 1)))",
           "return value[:1].reshape(1, *([1] * (ndim - 1)))", tests=("tests/test_rules.py",)),
    Mutant("a checkpoint drops the diagnostics", "rdpe_torch/checkpoint.py",
           '"diagnostics": {name: cpu(value) for name, value in sim.diagnostics.items()},', '"diagnostics": {},',
           tests=("tests/test_checkpoint.py",)),
    Mutant("a checkpoint's inputs are not restored", "rdpe_torch/checkpoint.py",
           'sim.inputs = {name: value.to(device) for name, value in data["inputs"].items()}', "pass",
           tests=("tests/test_checkpoint.py",)),
    Mutant("an autoreset world keeps the reward of its last step", "envs/core.py",
           "reward = torch.where(_rows(restart, reward), 0.0, reward)", "reward = reward",
           tests=("tests/test_env_autoreset.py",)),
    Mutant("a new episode keeps the old step count", "envs/core.py",
           "self.episode_step = torch.where(mask, 0, self.episode_step)", "self.episode_step = self.episode_step",
           tests=("tests/test_env_autoreset.py", "tests/test_envs.py")),
    # ---- the generated CPU pair kernel (rdpe_torch/pairwise/c_kernel.py)
    Mutant("the C kernel counts a particle as its own neighbor", "rdpe_torch/pairwise/c_kernel.py",
           "hits += {reach} & (j0 + t != q);", "hits += {reach};", tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's minimum image flips its sign", "rdpe_torch/pairwise/c_kernel.py",
           'f"const real d{axis} = p{axis} ? {result} : r{axis};"',
           'f"const real d{axis} = p{axis} ? -{result} : r{axis};"', tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's cell test forgets the query's period", "rdpe_torch/pairwise/c_kernel.py",
           'f"if (p{a}) c{a} -= {period}', 'f"if (0) c{a} -= {period}', tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's cell box shrunk to its lower corner", "rdpe_torch/pairwise/c_kernel.py",
           'f": {origin} + (double)(g{a} + 1) * {size}; "', 'f": {origin} + (double)g{a} * {size}; "',
           tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel skips the last cell offset", "rdpe_torch/pairwise/c_kernel.py",
           '"for (int64_t o = 0; o < num_offsets; ++o) {"', '"for (int64_t o = 0; o < num_offsets - 1; ++o) {"',
           tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's reach from a radius table halved", "rdpe_torch/pairwise/c_kernel.py",
           'return f"({m} * {m})"', 'return f"(0.25 * {m} * {m})"', tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's nearest ties go to the largest index", "rdpe_torch/pairwise/c_kernel.py",
           "(d2 == best{k} && indexj < besti{k})", "(d2 == best{k} && indexj > besti{k})",
           tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel's shared values computed for the first user only", "rdpe_torch/pairwise/c_kernel.py",
           'else " | ".join(dict.fromkeys(conditions))', 'else conditions[0]', tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel reads the own world's parameters from world 0", "rdpe_torch/pairwise/c_kernel.py",
           'f"params[{k} * num_worlds + wq]"', 'f"params[{k} * num_worlds]"', tests=("tests/test_c_kernel.py",)),
    Mutant("the C kernel takes max without NaN propagation", "rdpe_torch/expr/c.py",
           "return a != a ? a : (b != b ? b : (a < b ? b : a));", "return a < b ? b : a;",
           tests=("tests/test_c_kernel.py",)),
    Mutant("the skin's check against the full skin, not half of it", "rdpe_torch/spatial/skin.py",
           "most < self.skin / 2 else None", "most < self.skin else None", tests=('tests/test_skin.py',)),
    Mutant("the skin's table kept across a reset", "rdpe_torch/simulation.py",
           "self._spawn(seeds))\n        self.invalidate_tables()", "self._spawn(seeds))", tests=('tests/test_skin.py',)),
    Mutant("the skin's displacement without the minimum image", "rdpe_torch/spatial/skin.py",
           "disp = self.hash.grid.minimum_image(pos.detach().to(wide) - ref.to(wide))",
           "disp = pos.detach().to(wide) - ref.to(wide)", tests=('tests/test_skin.py',)),
    Mutant("the skin's table kept when the alive mask changed", "rdpe_torch/spatial/skin.py",
           "return most if births == 0 and most", "return most if most", tests=('tests/test_skin.py',)),
    Mutant("the C kernel's cell test not widened by a kept table's margin", "rdpe_torch/pairwise/c_kernel.py",
           "sqrt((double)reach2 * (1.0 + 1e-4)) + geo[9]", "sqrt((double)reach2 * (1.0 + 1e-4))",
           tests=('tests/test_skin.py',)),
    Mutant("the C kernel's cell test with the query wrapped into the box, not imaged next to its table cell",
           "rdpe_torch/pairwise/c_kernel.py", 'c{a} -= {period} * floor((c{a} - mid) / {period} + 0.5); }}")',
           'c{a} -= {period} * floor((c{a} - {origin}) / {period}); (void)mid; }}")', tests=('tests/test_skin.py',)),
    Mutant("the compiled list loop culls on a kept table", "rdpe_torch/spatial/cpu_loop.py",
           "int(not with_rank and not table.margin)", "int(not with_rank)", tests=('tests/test_skin.py',)),
]


def _copy_tree(dest: str) -> None:
    """The tree without environments, caches and outputs; the committed media (docs/media) stay:
    a test compares the README's GIF with what the main job makes. ``.mshim/rdpe_envs`` points
    at the copy's ``envs`` (the import name the environment tests use)."""
    skip = shutil.ignore_patterns(".venv", ".git", "__pycache__", "*.egg-info", ".pytest_cache", ".hypothesis",
                                  ".whl", "results", ".shim", ".mshim")
    outputs = shutil.ignore_patterns("*.gif", "*.mp4", "*.npz")

    def ignore(folder: str, names: list[str]) -> set[str]:
        media = os.path.relpath(folder, ROOT) == os.path.join("docs", "media")
        return set(skip(folder, names)) | (set() if media else set(outputs(folder, names)))

    shutil.copytree(ROOT, dest, ignore=ignore, dirs_exist_ok=True)
    os.makedirs(os.path.join(dest, ".mshim"), exist_ok=True)
    os.symlink(os.path.join(dest, "envs"), os.path.join(dest, ".mshim", "rdpe_envs"))


def _pytest(tree: str, files: list[str], timeout: int, extra: list[str] = ()) -> tuple[int | None, dict[str, str], str]:
    """Run pytest on ``files`` in ``tree``: (exit code or None on a timeout, {node id: PASSED/FAILED/
    ERROR/...} from the ``-rA`` summary, the output)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RDPE_TEST_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([tree, os.path.join(tree, "tests"), os.path.join(tree, ".mshim")])}
    command = [sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", *extra, *files]
    try:
        done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as err:
        out = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
        return None, _outcomes(out), out
    return done.returncode, _outcomes(done.stdout), done.stdout + "\n" + done.stderr


def _outcomes(stdout: str) -> dict[str, str]:
    out = {}
    for line in stdout.splitlines():
        word, _, rest = line.partition(" ")
        if word in ("PASSED", "FAILED", "ERROR", "XFAIL", "XPASS") and "::" in rest:
            out[rest.split(" - ")[0].strip()] = word
    return out


def baseline(files: list[str], timeout: int) -> dict[str, str]:
    """The outcome of every test of ``files`` on an unmodified copy of the tree."""
    with tempfile.TemporaryDirectory(prefix="mutant_baseline_") as tree:
        _copy_tree(tree)
        code, outcomes, _ = _pytest(tree, files, timeout)
    if code is None:
        raise SystemExit(f"the baseline ran past {timeout} s")
    return outcomes


def run_mutant(index: int, mutant: Mutant, passing: dict[str, str], timeout: int,
               logs: str | None = None) -> tuple[bool, str, float]:
    """(killed, the killing test or why it survived, seconds): the mutant's test files with ``-x``,
    the baseline's failures deselected; only a test that passed in the baseline kills."""
    with tempfile.TemporaryDirectory(prefix=f"mutant{index}_") as tree:
        _copy_tree(tree)
        path = os.path.join(tree, mutant.path)
        text = open(path).read()
        if text.count(mutant.old) != 1:
            return False, f"the mutation site is not unique in {mutant.path} ({text.count(mutant.old)} matches): update the list", 0.0
        with open(path, "w") as handle:
            handle.write(text.replace(mutant.old, mutant.new))
        files = list(mutant.tests)
        deselect = [f"--deselect={node}" for node, outcome in passing.items()
                    if outcome != "PASSED" and node.split("::")[0] in files]
        start = time.time()
        code, outcomes, output = _pytest(tree, files, timeout, ["-x", *deselect])
        seconds = time.time() - start
        if logs:
            os.makedirs(logs, exist_ok=True)
            with open(os.path.join(logs, f"mutant{index}.log"), "w") as handle:
                handle.write(f"{mutant.what}\n{mutant.path}: {mutant.old!r} -> {mutant.new!r}\n\n{output}")
        killers = [node for node, outcome in outcomes.items()
                   if outcome in ("FAILED", "ERROR") and passing.get(node) == "PASSED"]
        if killers:
            return True, killers[0], seconds
        if code is None:
            return False, f"its tests ran past {timeout} s", seconds
        if code == 0:
            return False, "every test passed", seconds
        return False, f"pytest exit {code}, but no test that passed in the baseline failed", seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", type=int, nargs="*", default=None, help="mutant numbers (see --list)")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--timeout", type=int, default=1800, help="seconds for one pytest run")
    parser.add_argument("--logs", default=os.path.join(ROOT, "benchmarks", "results", "mutants"),
                        help="where each mutant's test output is written")
    args = parser.parse_args()
    if args.list:
        for i, m in enumerate(MUTANTS):
            print(f"{i:2d}  {m.what}  ({m.path}; {', '.join(m.tests)})")
        return 0
    chosen = list(args.only if args.only is not None else range(len(MUTANTS)))
    missing = [i for i in chosen if not MUTANTS[i].tests]
    if missing:
        raise SystemExit(f"mutants {missing} name no test files")
    files = sorted({f for i in chosen for f in MUTANTS[i].tests})
    start = time.time()
    passing = baseline(files, args.timeout)
    bad = sorted(node for node, outcome in passing.items() if outcome != "PASSED")
    print(f"baseline ({len(files)} files, {time.time() - start:.0f} s): {len(passing) - len(bad)} tests pass"
          + (f"; not counted (fail on the unmodified tree): {', '.join(bad)}" if bad else ""), flush=True)
    killed = 0
    for i in chosen:
        ok, why, seconds = run_mutant(i, MUTANTS[i], passing, args.timeout, args.logs)
        killed += ok
        print(f"{i:2d} {'killed  ' if ok else 'SURVIVED'} {MUTANTS[i].what}: {why} ({seconds:.0f} s)", flush=True)
    print(f"kill rate: {killed}/{len(chosen)}")
    return 0 if killed == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
