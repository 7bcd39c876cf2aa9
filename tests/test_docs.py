"""Every Python snippet of the README and of docs/architecture.md runs as written (on the CPU),
and the README's media are what its main-job command makes."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def snippets(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


@pytest.mark.parametrize("doc", ["README.md", "docs/architecture.md"])
def test_every_python_snippet_runs(doc):
    blocks = snippets(ROOT / doc)
    assert blocks, f"{doc} has no python snippet"
    namespace: dict = {}
    for i, code in enumerate(blocks):  # in order, in one namespace, as a reader would paste them
        code = code.replace('device="cuda"', 'device="cpu"')
        try:
            exec(compile(code, f"{doc} snippet {i}", "exec"), namespace)
        except Exception as err:  # pragma: no cover - the failure message is the point
            raise AssertionError(f"{doc} snippet {i} failed: {type(err).__name__}: {err}\n{code}") from err


def _main_job() -> list[str]:
    """The README's main-job command, from its first bash block (after the pip install)."""
    block = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S)[0]
    command = block.strip().split("&&")[-1].strip()
    args = shlex.split(command)
    assert args[0].endswith("rdpe-torch"), command
    return args[1:]


def test_the_readme_gif_is_what_the_main_job_makes(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    args = _main_job()
    out = args.index("--out")
    committed = ROOT / "docs" / "media" / Path(args[out + 1]).name
    args[out + 1] = str(tmp_path / "made.gif")
    done = subprocess.run([sys.executable, "-m", "rdpe_torch", *args, "--no-progress"], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "RDPE_TORCH_THREADS": "auto"})
    assert done.returncode == 0, done.stderr
    made = np.stack(imageio.mimread(tmp_path / "made.gif"))
    theirs = np.stack(imageio.mimread(committed))
    assert made.shape == theirs.shape, (made.shape, theirs.shape)
    differing = int((made != theirs).any(axis=(1, 2, 3)).sum())
    assert differing == 0, (f"{differing} of {len(made)} frames of {committed.name} differ from what the README's command "
                            f"makes now: regenerate it with docs/media/make_media.sh")
