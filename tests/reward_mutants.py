"""Mutants of every task's reward (a flipped sign, a dropped term, a wrong scale), each of which
its test in ``tests/test_env_rewards.py`` must catch. Not part of the suite; run by hand from the
repository root (about a minute; it edits a file in place and restores it after each run):

    python tests/reward_mutants.py   # prints KILLED/SURVIVED per mutant, exits 1 on a survivor

The site list may be merged into ``tests/mutants.py`` (same form: path, old text, new text).
"""

from __future__ import annotations

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
M = [
 ("envs/herding.py", "reward = 5.0 * (potential", "reward = 4.0 * (potential", "herding"),
 ("envs/herding.py", ' - 0.01 + self.success_bonus', ' + 0.01 + self.success_bonus', "herding"),
 ("envs/herding.py", "potential = in_goal - distance - 0.3 * (drive - shepherd).norm(dim=-1)", "potential = in_goal - distance", "herding"),
 ("envs/herding.py", "+ self.success_bonus * success.to(state.dtype)", "", "herding"),
 ("envs/flock_steer.py", " + hit.to(state.dtype) - self", " - self", "flock_steer"),
 ("envs/flock_steer.py", "- self.contact_penalty * contact", "+ self.contact_penalty * contact", "flock_steer"),
 ("envs/flock_steer.py", "5.0 * (ts[\"distance\"] - distance)", "5.0 * (ts[\"distance\"] - after)", "flock_steer"),
 ("envs/epidemic.py", " - self.action_cost * restriction", "", "epidemic"),
 ("envs/epidemic.py", "(0.5 - params[:, 1]) / 0.45", "(0.5 - params[:, 1]) / 0.5", "epidemic"),
 ("envs/epidemic.py", "- self.new_case_weight * new_cases", "+ self.new_case_weight * new_cases", "epidemic"),
 ("envs/navigation.py", "- self.contact_penalty * touching.to(dtype)", "+ self.contact_penalty * touching.to(dtype)", "navigation"),
 ("envs/navigation.py", "+ self.goal_bonus * arrived.to(dtype))", ")", "navigation"),
 ("envs/navigation.py", "reward = (5.0 * (ts", "reward = (2.5 * (ts", "navigation"),
 ("envs/temperature.py", "reward = -error / (T_HIGH - T_LOW)", "reward = -error / T_HIGH", "temperature"),
 ("envs/temperature.py", "reward = -error / (T_HIGH - T_LOW)", "reward = -error ** 2 / (T_HIGH - T_LOW)", "temperature"),
 ("envs/evasion.py", "reward = 0.1 - (0.1 + self.catch_penalty)", "reward = 0.1 - self.catch_penalty", "evasion"),
 ("envs/agent_tasks.py", "reward = -distance + 0.5 * align", "reward = -distance - 0.5 * align", "flocking"),
 ("envs/agent_tasks.py", "reward = -distance + 0.5 * align - self.contact_penalty * touching.to(state.dtype)", "reward = -distance + 0.5 * align", "flocking"),
 ("envs/agent_tasks.py", "+ self.goal_bonus * done[:, None].to(dt))", "+ self.goal_bonus * at_goal.to(dt))", "multi_navigation"),
 ("envs/agent_tasks.py", "reward = (5.0 * (ts[\"distance\"] - distance) - self.contact_penalty * touching.to(dt)", "reward = (5.0 * (ts[\"distance\"] - distance)", "multi_navigation"),
 ("envs/agent_tasks.py", "reward = team[:, None] + 5.0 * (own - ts[\"own\"])", "reward = team[:, None]", "dispersion"),
 ("envs/agent_tasks.py", "team = 5.0 * (potential - ts[\"potential\"])", "team = 2.0 * (potential - ts[\"potential\"])", "dispersion"),
 ("envs/agent_tasks.py", "potential = fraction - nearest_agent.mean(1)", "potential = fraction", "dispersion"),
]


def main() -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    killed = 0
    os.chdir(ROOT)
    for path, old, new, test in M:
        src = open(path).read()
        assert src.count(old) == 1, (path, old, src.count(old))
        open(path, "w").write(src.replace(old, new))
        try:
            r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                                f"tests/test_env_rewards.py::test_{test}_reward"], env=env, capture_output=True, text=True)
        finally:
            open(path, "w").write(src)
        ok = r.returncode != 0
        killed += ok
        print("KILLED" if ok else "SURVIVED", path, repr(old[:50]), "->", repr(new[:50]), flush=True)
    print(f"{killed}/{len(M)} killed")
    sys.exit(0 if killed == len(M) else 1)


if __name__ == "__main__":
    main()
