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
    """The README's command makes a valid GIF of the committed one's size and frame count, and the
    same command run twice on this machine makes the same bytes. Floats are bitwise reproducible
    on one machine and build only (Intel and AMD pick different vector kernels, and a chaotic flock
    amplifies the last bit), so no pixel of it is compared with the committed file."""
    imageio = pytest.importorskip("imageio.v2")
    args = _main_job()
    out = args.index("--out")
    committed = ROOT / "docs" / "media" / Path(args[out + 1]).name
    made = []
    for run in range(2):
        args[out + 1] = str(tmp_path / f"made{run}.gif")
        if run == 1:  # the repeat at a smaller size: same seed, same machine, same bytes
            args[args.index("--n") + 1], args[args.index("--steps") + 1] = "300", "24"
        done = subprocess.run([sys.executable, "-m", "rdpe_torch", *args, "--no-progress"], capture_output=True,
                              text=True, timeout=600, env={**os.environ, "RDPE_TORCH_THREADS": "auto"})
        assert done.returncode == 0, done.stderr
        made.append(Path(args[out + 1]))
    frames = np.stack(imageio.mimread(made[0]))
    theirs = np.stack(imageio.mimread(committed))
    assert frames.shape == theirs.shape, (frames.shape, theirs.shape)
    assert frames.std() > 0 and (frames[0] != frames[-1]).any(), "the GIF shows nothing moving"
    args[out + 1] = str(tmp_path / "again.gif")
    again = subprocess.run([sys.executable, "-m", "rdpe_torch", *args, "--no-progress"], capture_output=True, text=True,
                           timeout=600, env={**os.environ, "RDPE_TORCH_THREADS": "auto"})
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "again.gif").read_bytes() == made[1].read_bytes(), "the same command made different GIFs"

@pytest.mark.fast
def test_the_rule_index_in_docs_is_the_registrys_and_every_rule_is_documented():
    from rdpe_torch.rules.registry import END, START, library_rules, markdown_index

    text = (ROOT / "docs" / "rules.md").read_text()
    block = START + text.split(START, 1)[1].split(END, 1)[0] + END
    assert block == markdown_index(), "docs/rules.md's rule index is stale: python -m rdpe_torch.rules.registry"
    prose = text.replace(block, "")
    undocumented = [name for name in library_rules() if f"`{name}`" not in prose]
    assert not undocumented, f"rules the registry has and docs/rules.md does not describe: {undocumented}"
