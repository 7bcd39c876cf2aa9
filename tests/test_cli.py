"""Every CLI subcommand runs in a subprocess; bad arguments answer with one line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "rdpe_torch", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_list():
    out = cli("list")
    assert out.returncode == 0
    assert "boids" in out.stdout and "infection" in out.stdout


@pytest.mark.parametrize("suffix", ["gif", "mp4", "npz"])
def test_run_writes_outputs(tmp_path, suffix):
    path = tmp_path / f"scene.{suffix}"
    out = cli("run", "infection", "--n", "200", "--steps", "6", "--every", "2", "--size", "64", "--out", str(path),
              "--no-progress")
    assert out.returncode == 0, out.stderr
    assert path.exists() and path.stat().st_size > 0
    assert "steps/s" in out.stdout and "particle-steps/s" in out.stdout
    if suffix == "npz":
        data = np.load(path)
        assert data["trajectory"].shape == (4, 1, 200, 2)


def test_run_without_output_and_bench_quick(tmp_path):
    assert cli("run", "bouncing", "--n", "50", "--steps", "5", "--no-progress").returncode == 0
    out = cli("bench", "step", "neighbors", "--quick", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "step_cpu.json").exists() and (tmp_path / "neighbor_query_cpu.md").exists()


@pytest.mark.parametrize("args,needle", [
    (["run", "nope"], "unknown 'nope'"),
    (["run", "boids", "--steps", "-1"], "--steps"),
    (["run", "boids", "--out", "a.txt"], "--out"),
    (["run", "boids", "--device", "banana"], "device"),
    (["run", "boids", "--n", "abc"], "invalid int value"),
    (["bench", "everything"], "unknown"),
    (["fly"], "invalid choice"),
])
def test_bad_arguments_answer_in_one_line(args, needle):
    out = cli(*args)
    assert out.returncode == 2
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr
