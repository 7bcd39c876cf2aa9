"""The Triton-interpreter scripts (``interpret_fused.py``, ``interpret_adjoint.py``), started in the
background as soon as collection selects a test that reads them.

Each script is minutes of one process on one core. Run one after the other in a background
thread from the start of the session, they overlap the rest of the suite on the second core
instead of adding to it; the module fixtures of ``test_backends.py`` and ``test_adjoint.py`` wait
for their script's results (and run it themselves where it was not started: a file run alone).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import threading

HERE = os.path.dirname(os.path.abspath(__file__))
SCRIPTS = {"test_backends.py": "interpret_fused.py", "test_adjoint.py": "interpret_adjoint.py"}
TIMEOUT_S = 900

_done: dict[str, threading.Event] = {}
_results: dict[str, tuple[dict | None, str]] = {}
_procs: list[subprocess.Popen] = []
_stopping = threading.Event()


def available() -> bool:
    return importlib.util.find_spec("triton") is not None


def _run(script: str) -> tuple[dict | None, str]:
    out = os.path.join(tempfile.mkdtemp(prefix="interpreter-"), "results.json")
    env = {**os.environ, "TRITON_INTERPRET": "1", "INTERPRET_RESULTS": out,
           "PYTHONPATH": HERE + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    _procs.append(proc)
    try:
        log, _ = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        log, _ = proc.communicate()
        log += f"\n(killed after {TIMEOUT_S} s)"
    if not os.path.exists(out):
        return None, log
    with open(out) as f:
        return json.load(f), log


def start(scripts: list[str]) -> None:
    """Run ``scripts`` one after the other in a background thread (each once per session)."""
    todo = [s for s in scripts if s not in _done]
    for script in todo:
        _done[script] = threading.Event()

    def chain() -> None:
        for script in todo:
            _results[script] = (None, "the session ended first") if _stopping.is_set() else _run(script)
            _done[script].set()

    threading.Thread(target=chain, name="interpreter-runs", daemon=True).start()


def results(script: str) -> tuple[dict | None, str]:
    """The script's check results by name (None if it wrote none) and its output; waits for it."""
    if script not in _done:
        start([script])
    _done[script].wait()
    return _results[script]


def stop() -> None:
    """End the session's scripts still running (a run that stopped early, ``-x``)."""
    _stopping.set()
    for proc in _procs:
        if proc.poll() is None:
            proc.kill()
