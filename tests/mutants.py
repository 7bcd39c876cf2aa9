"""Mutation check: deliberate breakages of the engine, each of which the default tests must catch.

Every mutant is one textual change to a copy of the tree (forces zeroed, a sign flipped, a
radius test off, a neighbor dropped, a gradient detached, ...). The default test command then
runs on the copy, stopping at the first failure; a mutant is *killed* when some test fails. Not
part of the test suite (it runs the suite once per mutant); run it by hand:

    python tests/mutants.py            # every mutant; prints the kill rate, exits 1 on a survivor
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


MUTANTS = [
    Mutant("Separate's force zeroed", "rdpe_torch/rules/flocking.py",
           'ctx.accelerate(-ctx.sums()["away"] * ctx.scalar(self.strength))',
           'ctx.accelerate(0 * ctx.sums()["away"] * ctx.scalar(self.strength))'),
    Mutant("Cohere's sign flipped", "rdpe_torch/rules/flocking.py",
           "ctx.accelerate(cohesion(ctx.sums(), ctx, self.radius, 1e-6, self.smooth) * ctx.scalar(self.strength))",
           "ctx.accelerate(-cohesion(ctx.sums(), ctx, self.radius, 1e-6, self.smooth) * ctx.scalar(self.strength))"),
    Mutant("InteractionMatrix's force zeroed", "rdpe_torch/rules/interactions.py",
           'ctx.accelerate(ctx.sums()["force"])', 'ctx.accelerate(0 * ctx.sums()["force"])'),
    Mutant("Lennard-Jones' sign flipped", "rdpe_torch/rules/interactions.py",
           'return -ctx.sums()["push"]', 'return ctx.sums()["push"]'),
    Mutant("the radius test 1% short", "rdpe_torch/pairwise/terms.py",
           "keep = (pair.dist2 if dist2 is None else dist2) < radius * radius",
           "keep = (pair.dist2 if dist2 is None else dist2) < 0.98 * radius * radius"),
    Mutant("a row of neighbor cells dropped", "rdpe_torch/spatial/pairs.py",
           "    return [tuple(reversed(c)) for c in itertools.product(*reversed(per_axis))]",
           "    return [tuple(reversed(c)) for c in itertools.product(*reversed(per_axis))][:-1]"),
    Mutant("edge lists not mirrored (each pair seen from one side)", "rdpe_torch/pairwise/backends.py",
           "        first, second = torch.cat([first, second]), torch.cat([second, first])\n"
           "        disp, dist2 = torch.cat([disp, -disp]), torch.cat([dist2, dist2])",
           "        pass"),
    Mutant("distances detached from the gradient", "rdpe_torch/pairwise/torch_pairs.py",
           'return self._lazy("dist", lambda: pair_distance(self.dist2))',
           'return self._lazy("dist", lambda: pair_distance(self.dist2).detach())'),
    Mutant("particles never move", "rdpe_torch/program.py",
           "changes.pos = torch.where(moving, state.pos + changes.vel * dt, state.pos)",
           "changes.pos = torch.where(moving, state.pos + 0 * changes.vel * dt, state.pos)"),
    Mutant("the step counter advances by two", "rdpe_torch/program.py",
           '"step": state.step + 1}', '"step": state.step + 2}'),
    Mutant("Verlet's last half kick missing", "rdpe_torch/program.py",
           "vel = torch.where(mid.alive_mask()[..., None], mid.vel + accel * (dt / 2), mid.vel)",
           "vel = mid.vel"),
    Mutant("the minimum image rounds down", "rdpe_torch/spatial/geometry.py",
           "return d - length * floor(d / length + 0.5)", "return d - length * floor(d / length)"),
    Mutant("drag at half its rate", "rdpe_torch/rules/physics.py",
           "factor = math.exp(-k * ctx.dt) if not isinstance(k, Tensor) else torch.exp(-k * ctx.dt)",
           "factor = math.exp(-k * ctx.dt / 2) if not isinstance(k, Tensor) else torch.exp(-k * ctx.dt / 2)"),
    Mutant("Typed acts on every particle", "rdpe_torch/rules/types.py",
           "        self.rule.apply(child)\n        ctx.merge(child, mask)",
           "        self.rule.apply(child)\n        ctx.merge(child, torch.ones_like(mask))"),
    Mutant("worlds share one random stream", "rdpe_torch/random.py",
           "bits = mix32(keys[:, None] ^ mix32(index * _GOLDEN))",
           "bits = mix32(keys[:1, None] ^ mix32(index * _GOLDEN)).expand(keys.shape[0], -1)"),
    Mutant("the generated kernel adds where it subtracts", "rdpe_torch/expr/triton.py",
           '_BINARY = {"add": "+", "sub": "-",', '_BINARY = {"add": "+", "sub": "+",'),
    Mutant("the fused backward halves its gradients", "rdpe_torch/pairwise/fused.py",
           "            out[5 + i] = g", "            out[5 + i] = 0.5 * g"),
    Mutant("nearest ties go to the largest index", "rdpe_torch/pairwise/torch_pairs.py",
           "torch.where(at_best, col, none), \"amin\"", "torch.where(at_best, -col, none), \"amin\""),
    Mutant("bounces ignore the restitution", "rdpe_torch/rules/boundaries.py",
           "factor = sign * torch.pow(restitution, reflections)",
           "factor = sign * torch.pow(torch.ones_like(reflections), reflections)"),
    Mutant("dense lists keep slots beyond the radius", "rdpe_torch/pairwise/torch_pairs.py",
           "keep = valid & term_mask(term, raw, params)", "keep = valid | term_mask(term, raw, params)"),
]


def _copy_tree(dest: str) -> None:
    """The tree without environments, caches and outputs; the committed media (docs/media) stay:
    a test compares the README's GIF with what the main job makes."""
    skip = shutil.ignore_patterns(".venv", ".git", "__pycache__", "*.egg-info", ".pytest_cache", ".hypothesis",
                                  ".whl", "results")
    outputs = shutil.ignore_patterns("*.gif", "*.mp4", "*.npz")

    def ignore(folder: str, names: list[str]) -> set[str]:
        media = os.path.relpath(folder, ROOT) == os.path.join("docs", "media")
        return set(skip(folder, names)) | (set() if media else set(outputs(folder, names)))

    shutil.copytree(ROOT, dest, ignore=ignore, dirs_exist_ok=True)


# The default suite, the files that check physics and backends first (the same tests; with -x a
# mutant is killed sooner). Any file not named here runs after them.
FIRST = ["test_backends.py", "test_rules.py", "test_rules_events.py", "test_rules_signals.py",
         "test_rules_messages.py", "test_rules_bonds.py", "test_rules_looks.py", "test_rules_lifecycles.py",
         "test_rules_divergences.py", "test_module.py", "test_hard_cases.py", "test_simulation.py", "test_spatial.py"]


def _suite_order(tree: str) -> list[str]:
    names = sorted(n for n in os.listdir(os.path.join(tree, "tests")) if n.startswith("test_") and n.endswith(".py"))
    return [os.path.join("tests", n) for n in [n for n in FIRST if n in names] + [n for n in names if n not in FIRST]]


def run_mutant(index: int, mutant: Mutant, timeout: int, logs: str | None = None) -> tuple[bool, str, float]:
    """(killed, the first failing test or why it survived, seconds); the suite's output goes to
    ``logs/mutant<index>.log`` when ``logs`` is given."""
    with tempfile.TemporaryDirectory(prefix=f"mutant{index}_") as tree:
        _copy_tree(tree)
        path = os.path.join(tree, mutant.path)
        text = open(path).read()
        if text.count(mutant.old) != 1:
            return False, f"the mutation site is not unique in {mutant.path} ({text.count(mutant.old)} matches): update the list", 0.0
        with open(path, "w") as handle:
            handle.write(text.replace(mutant.old, mutant.new))
        env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.path.join(tree, "tests"), "OMP_NUM_THREADS": "1"}
        start = time.time()
        try:
            done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *_suite_order(tree)],
                                  cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return False, f"the suite ran past {timeout} s", time.time() - start
        seconds = time.time() - start
        if logs:
            os.makedirs(logs, exist_ok=True)
            with open(os.path.join(logs, f"mutant{index}.log"), "w") as handle:
                handle.write(f"{mutant.what}\n{mutant.path}: {mutant.old!r} -> {mutant.new!r}\n\n{done.stdout}\n{done.stderr}")
        failed = [line for line in done.stdout.splitlines() if line.startswith("FAILED") or line.startswith("ERROR")]
        if done.returncode == 0:
            return False, "every test passed", seconds
        return True, failed[0] if failed else f"pytest exit {done.returncode}", seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", type=int, nargs="*", default=None, help="mutant numbers (see --list)")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--timeout", type=int, default=1800)
    parser.add_argument("--logs", default=os.path.join(ROOT, "benchmarks", "results", "mutants"),
                        help="where each mutant's test output is written")
    args = parser.parse_args()
    if args.list:
        for i, m in enumerate(MUTANTS):
            print(f"{i:2d}  {m.what}  ({m.path})")
        return 0
    chosen = args.only if args.only is not None else range(len(MUTANTS))
    killed = 0
    for i in chosen:
        ok, why, seconds = run_mutant(i, MUTANTS[i], args.timeout, args.logs)
        killed += ok
        print(f"{i:2d} {'killed  ' if ok else 'SURVIVED'} {MUTANTS[i].what}: {why} ({seconds:.0f} s)", flush=True)
    total = len(list(chosen))
    print(f"kill rate: {killed}/{total}")
    return 0 if killed == total else 1


if __name__ == "__main__":
    sys.exit(main())
