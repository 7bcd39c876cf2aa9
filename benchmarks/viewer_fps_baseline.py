"""Run benchmarks/viewer_fps.py against the viewer of another checkout (the baseline of the
figures in benchmarks/NOTES.md): older viewers lack ``Viewer.stop_loop``, which is patched in.

    git archive 57e60fb rdpe_torch | tar -x -C /tmp/base
    PYTHONPATH=/tmp/base python benchmarks/viewer_fps_baseline.py --preset bouncing --n 10000 --seconds 1 --repeats 20
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

from rdpe_torch.viewer import server


def _stop_loop(self) -> None:
    if self._thread is None:
        return
    self._stop.set()
    self._thread.join(timeout=10)
    self._thread = None
    self._stop.clear()


if __name__ == "__main__":
    if not hasattr(server.Viewer, "stop_loop"):
        server.Viewer.stop_loop = _stop_loop
    sys.argv = ["viewer_fps.py", *sys.argv[1:]]
    runpy.run_path(str(Path(__file__).with_name("viewer_fps.py")), run_name="__main__")
