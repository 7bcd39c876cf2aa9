"""Neighbor-query benchmark: ``radius_graph`` side by side with vesin, scipy's cKDTree and brute force.

Workload: N points uniform in a cube of side ``10 * (N / 1e4) ** (1/3)``, cutoff 0.9, so about
30 neighbors per point (the density of vesin's 10k-points-in-a-10^3-box case). Every library
returns the half list (each unordered pair once) of the same float64 points, and the pair sets
are checked equal; then the full list: ``radius_graph(x, r)`` as a PyG user calls it (float32,
every ordered pair, sorted) and unsorted, against vesin's full list. Times are medians over repeats after a warm-up call, in one process; the
libraries are called in rounds (each round calls each once) so that the noise of a shared
machine falls on all of them alike.

Run: ``python -m rdpe_torch.bench.neighbors [--sizes 10000 100000 1000000] [--out DIR]``.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from ..spatial import radius_graph
from ..threads import set_threads
from .timing import machine_description, markdown_table, time_call, time_interleaved, write_report

CUTOFF = 0.9
BRUTE_FORCE_LIMIT = 20_000  # O(N^2): beyond this the reference would take minutes


def uniform_points(n: int, seed: int = 0) -> np.ndarray:
    side = 10.0 * (n / 1e4) ** (1.0 / 3.0)
    return np.random.default_rng(seed).uniform(0.0, side, (n, 3))


def _pair_keys(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
    return np.sort(np.minimum(i, j) * n + np.maximum(i, j))


def _brute_half(points: torch.Tensor, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = [], []
    for a in range(0, points.shape[0], 2048):
        d2 = torch.cdist(points[a : a + 2048], points).square_()
        i, j = (d2 < cutoff * cutoff).nonzero(as_tuple=True)
        keep = i + a < j
        rows.append((i[keep] + a).numpy())
        cols.append(j[keep].numpy())
    return np.concatenate(rows), np.concatenate(cols)


def run(sizes: list[int], repeats: int | None = None) -> tuple[dict, list[dict[str, Any]], str]:
    """Time every library at every size; returns (machine, rows, markdown)."""
    import vesin
    from scipy.spatial import cKDTree

    rows = []
    for n in sizes:
        reps = repeats or (15 if n <= 20_000 else 11 if n <= 200_000 else 3)
        points = uniform_points(n)
        x64 = torch.from_numpy(points)
        x32 = x64.float()
        nl = vesin.NeighborList(cutoff=CUTOFF, full_list=False)
        nl_full = vesin.NeighborList(cutoff=CUTOFF, full_list=True)

        timings, out = time_interleaved(
            {
                "vesin": lambda: nl.compute(points, box=np.zeros((3, 3)), periodic=False, quantities="ij"),
                "ours_f64": lambda: radius_graph(x64, CUTOFF, half=True, sort=False),
                "ours_f32": lambda: radius_graph(x32, CUTOFF, half=True, sort=False),
                "ours_f32_sorted": lambda: radius_graph(x32, CUTOFF, half=True),
                "ckdtree": lambda: cKDTree(points).query_pairs(CUTOFF, output_type="ndarray"),
                "vesin_full": lambda: nl_full.compute(points, box=np.zeros((3, 3)), periodic=False, quantities="ij"),
                "ours_default": lambda: radius_graph(x32, CUTOFF),
                "ours_full_unsorted": lambda: radius_graph(x32, CUTOFF, sort=False),
            },
            repeats=reps,
        )
        vi, vj = out["vesin"]
        e64, e32, kd = out["ours_f64"], out["ours_f32"], out["ckdtree"]
        reference = _pair_keys(vi, vj, n)
        same64 = np.array_equal(_pair_keys(e64[0].numpy(), e64[1].numpy(), n), reference)
        same_kd = np.array_equal(_pair_keys(kd[:, 0], kd[:, 1], n), reference)
        # float32 rounding may move pairs within ~1e-7 of the cutoff across it; count them
        diff32 = np.setxor1d(_pair_keys(e32[0].numpy(), e32[1].numpy(), n), reference)
        fi, fj = out["vesin_full"]
        full_reference = np.sort(np.asarray(fi, dtype=np.int64) * n + np.asarray(fj, dtype=np.int64))
        default = out["ours_default"]
        full_keys = default[1].numpy().astype(np.int64) * n + default[0].numpy()  # (center, neighbor)
        full_diff = np.setxor1d(full_keys, full_reference)
        row = {
            "n": n,
            "pairs": int(reference.size),
            **timings,
            "same_pairs_f64": bool(same64),
            "same_pairs_ckdtree": bool(same_kd),
            "f32_boundary_differences": int(diff32.size),
            "full_f32_boundary_differences": int(full_diff.size),
            "default_sorted": bool(np.all(np.diff(full_keys) > 0)),
        }
        if n <= BRUTE_FORCE_LIMIT:
            t_brute, (bi, bj) = time_call(lambda: _brute_half(x64, CUTOFF), repeats=3)
            row["brute"] = t_brute
            row["same_pairs_brute"] = bool(np.array_equal(_pair_keys(bi, bj, n), reference))
        rows.append(row)
        print(_summary(row), flush=True)
    machine = machine_description("cpu")
    return machine, rows, _markdown(machine, rows)


def _ms(t) -> str:
    return f"{t.median * 1e3:.1f}"


def _summary(row: dict) -> str:
    v = row["vesin"].median
    return (
        f"n={row['n']:>8} pairs={row['pairs']:>9} vesin {_ms(row['vesin'])} ms | ours f64 {_ms(row['ours_f64'])} ms "
        f"({row['ours_f64'].median / v:.2f}x) f32 {_ms(row['ours_f32'])} ms ({row['ours_f32'].median / v:.2f}x) "
        f"| cKDTree {_ms(row['ckdtree'])} ms | same pairs: {row['same_pairs_f64']}\n"
        f"           full list: vesin {_ms(row['vesin_full'])} ms | ours default call (sorted) "
        f"{_ms(row['ours_default'])} ms ({row['ours_default'].median / row['vesin_full'].median:.2f}x), unsorted "
        f"{_ms(row['ours_full_unsorted'])} ms ({row['ours_full_unsorted'].median / row['vesin_full'].median:.2f}x)"
    )


def _markdown(machine: dict, rows: list[dict]) -> str:
    header = ["N", "pairs", "vesin ms", "ours f64 ms (× vesin)", "ours f32 ms (× vesin)", "ours f32 sorted ms",
              "cKDTree ms (× vesin)", "brute f64 ms", "same pair set", "full: vesin ms",
              "full: `radius_graph(x, r)` ms (× vesin)", "full unsorted ms (× vesin)"]
    table = []
    for r in rows:
        v = r["vesin"].median
        same = r["same_pairs_f64"] and r["same_pairs_ckdtree"] and r.get("same_pairs_brute", True)
        table.append([
            f"{r['n']:,}", f"{r['pairs']:,}", _ms(r["vesin"]),
            f"{_ms(r['ours_f64'])} ({r['ours_f64'].median / v:.2f}×)",
            f"{_ms(r['ours_f32'])} ({r['ours_f32'].median / v:.2f}×)",
            _ms(r["ours_f32_sorted"]),
            f"{_ms(r['ckdtree'])} ({r['ckdtree'].median / v:.2f}×)",
            _ms(r["brute"]) if "brute" in r else "–",
            ("yes" if same else "NO") + (f" (f32: {r['f32_boundary_differences']} at the cutoff)"
                                         if r["f32_boundary_differences"] else ""),
            _ms(r["vesin_full"]),
            f"{_ms(r['ours_default'])} ({r['ours_default'].median / r['vesin_full'].median:.2f}×)",
            f"{_ms(r['ours_full_unsorted'])} ({r['ours_full_unsorted'].median / r['vesin_full'].median:.2f}×)",
        ])
    title = (f"Half neighbor list (then the full list), uniform points, cutoff {CUTOFF} (~30 neighbors/point). "
             f"{machine['cpu']}, torch threads {machine['torch_threads']}, torch {machine['torch']}. "
             f"Median of repeats after warm-up.\n\n")
    return title + markdown_table(header, table)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch intra-op threads (default: as set; vesin's CPU list is serial, so 1 compares like with like)")
    args = parser.parse_args(argv)
    if args.threads is not None:  # the engine's policy (it sets torch's count per call) and torch's
        set_threads(args.threads)
        torch.set_num_threads(args.threads)
    machine, rows, markdown = run(args.sizes, args.repeats)
    path = write_report(args.out, "neighbor_query_cpu", machine, rows, markdown)
    print(markdown)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
