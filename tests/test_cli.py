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


@pytest.mark.parametrize("args,needle", [
    (["--out", "/nonexistent/folder/x.gif"], "--out: the folder '/nonexistent/folder' does not exist"),
    (["--out", "/nonexistent/folder/x.npz"], "does not exist"),
    (["--fps", "0", "--out", "x.gif"], "--fps: expected at least 1"),
    (["--fps", "-3", "--out", "x.mp4"], "--fps: expected at least 1"),
    (["--every", "0", "--out", "x.npz"], "--every: expected at least 1"),
    (["--every", "-1", "--out", "x.gif"], "--every: expected at least 1"),
    (["--dt", "1e300"], "--dt: expected a positive number"),
    (["--threads", "zero"], "--threads"),
])
def test_argument_errors_come_before_any_work(tmp_path, args, needle):
    """A billion steps of a million particles: only an error found before the work returns in time."""
    out = cli("run", "boids", "--n", "1000000", "--steps", "1000000000", *args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], out.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_output_paths_are_written_as_given_and_particle_free_scenes_refuse_particles(tmp_path):
    out = cli("run", "bouncing", "--n", "30", "--steps", "10", "--out", str(tmp_path / "X.NPZ"), "--no-progress")
    assert out.returncode == 0 and (tmp_path / "X.NPZ").exists() and not (tmp_path / "X.NPZ.npz").exists()
    assert "simulated in" in out.stdout
    out = cli("run", "gray_scott", "--n", "300")
    assert out.returncode == 2 and "no particles" in out.stderr


def test_usage_version_and_help():
    bare = cli()
    assert bare.returncode == 2 and "usage: rdpe-torch" in bare.stderr
    assert cli("--version").stdout.startswith("rdpe-torch ")
    text = cli("run", "--help").stdout
    for option in ("--steps", "--seed", "--fps", "--device", "--threads", "--every"):
        assert option in text
    assert "(default: 300)" in text


def test_ctrl_c_keeps_the_frames_made_so_far(tmp_path):
    import signal
    import time

    path = tmp_path / "cut.gif"
    proc = subprocess.Popen([sys.executable, "-m", "rdpe_torch", "run", "boids", "--n", "500", "--steps", "100000",
                             "--every", "25", "--size", "32", "--out", str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            # where the suite runs with SIGINT ignored (a background job without job control), undo it
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until it is stepping (the progress bar prints)
        time.sleep(1.0)
        if proc.poll() is not None:
            break
        if proc.stderr and _has_progress(proc):
            break
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)  # a loaded machine: frames are few (every 25 steps), time is not the point
    assert proc.returncode == 130, stderr
    assert "interrupted after" in stderr and "kept what was made" in stderr
    assert path.exists() and path.stat().st_size > 0 and "wrote" in stdout


def _has_progress(proc) -> bool:
    import select

    ready, _, _ = select.select([proc.stderr], [], [], 0)
    return bool(ready) and "step" in proc.stderr.read(64)
