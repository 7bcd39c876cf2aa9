"""radius_graph for a GNN: build edges of a batch of point clouds and run one message-passing
layer in plain torch (no torch-cluster, no PyG needed; the edge_index is PyG's format).

Run: python examples/radius_graph_gnn.py [--smoke]
"""

import argparse

import torch

from rdpe_torch import radius_graph


class MessagePassing(torch.nn.Module):
    """h_i' = h_i + sum_j MLP(h_j, |x_j - x_i|)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.mlp = torch.nn.Sequential(torch.nn.Linear(width + 1, width), torch.nn.SiLU(), torch.nn.Linear(width, width))

    def forward(self, h, pos, edge_index):
        src, dst = edge_index  # flow source_to_target: messages from src (neighbor) to dst (center)
        dist = (pos[src] - pos[dst]).norm(dim=-1, keepdim=True)
        messages = self.mlp(torch.cat([h[src], dist], -1))
        return h + torch.zeros_like(h).index_add_(0, dst, messages)


def main(clouds: int, points: int) -> None:
    gen = torch.Generator().manual_seed(0)
    pos = torch.rand(clouds * points, 3, generator=gen) * 4.0
    batch = torch.arange(clouds).repeat_interleave(points)  # need not be sorted
    edge_index = radius_graph(pos, r=0.5, batch=batch)  # exact: no silent 32-neighbor cap
    degree = torch.bincount(edge_index[1], minlength=pos.shape[0]).float()
    print(f"{edge_index.shape[1]} edges, mean degree {degree.mean():.1f}, max {int(degree.max())}")
    assert (batch[edge_index[0]] == batch[edge_index[1]]).all()  # never across clouds

    layer = MessagePassing(16)
    h = torch.randn(pos.shape[0], 16, generator=gen)
    out = layer(h, pos, edge_index)
    out.pow(2).mean().backward()
    print(f"features {tuple(out.shape)}, gradient norm {layer.mlp[0].weight.grad.norm():.3f}")

    # periodic boxes work too: a 4 x 4 x 4 box wrapping on every axis
    periodic = radius_graph(pos, r=0.5, batch=batch, box=[4.0, 4.0, 4.0])
    print(f"periodic box: {periodic.shape[1]} edges (more: pairs across the faces)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    smoke = parser.parse_args().smoke
    main(2 if smoke else 8, 200 if smoke else 2000)
