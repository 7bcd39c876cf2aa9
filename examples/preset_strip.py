"""Render the last frame of several presets side by side: the README's thumbnail strip.

    python examples/preset_strip.py docs/img/rdpe_presets.png agent_demo crystal_growth ...
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

import rdpe_torch as rt
from rdpe_torch.render import Renderer

SIZES = {"agent_demo": (500, 300), "inbox": (2500, 120), "bioluminescent_deep_sea": (4000, 120),
         "crystal_growth": (4000, 240), "mycelial_network": (1510, 300), "chemistry": (800, 240), "rope": (40, 400),
         "cloth": (400, 400), "soft_body": (33, 500), "fire": (2000, 120), "fountain": (2000, 150),
         "explosion": (2000, 50), "smoke": (2000, 200), "sparkler": (2000, 60), "rain": (2000, 100),
         "shockwave": (4000, 150), "glow": (4000, 150), "aurora": (6000, 200), "lorenz_attractor": (4000, 300),
         "black_hole": (5000, 200), "galaxy_classic": (4000, 200), "particle_life_classic": (2000, 200)}


def main(path: str, names: list[str], size: int = 128) -> None:
    tiles = []
    for name in names:
        n, steps = SIZES.get(name, (1000, 120))
        sim = rt.make(name, n, seed=0)
        sim.run(steps)
        tiles.append(Renderer.for_scene(sim, size=(size, size), radius=1.2)(sim.state)[0])
    strip = torch.cat(tiles, 1).cpu().numpy()
    import imageio.v2 as imageio  # noqa: PLC0415

    imageio.imwrite(path, strip)
    print(f"wrote {path}: {', '.join(names)}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    if sys.argv[1:] == ["--smoke"]:  # the test suite's quick run: two small tiles into a temporary file
        import tempfile  # noqa: PLC0415

        SIZES.update({"agent_demo": (60, 3), "rope": (10, 3)})
        main(str(Path(tempfile.mkdtemp()) / "strip.png"), ["agent_demo", "rope"], size=32)
    else:
        main(sys.argv[1], sys.argv[2:])
