"""Communication graphs as undirected weighted edge lists over robot indices (numpy and the standard library only)."""

from __future__ import annotations

import numpy as np

from swarm.law import Neighbourhood


def components(n: int, edges_i, edges_j) -> list[list[int]]:
    """Connected components of an undirected graph on nodes 0..n-1, each sorted, ordered by their smallest node."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in zip(np.asarray(edges_i).tolist(), np.asarray(edges_j).tolist()):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for node in range(n):
        groups.setdefault(find(node), []).append(node)
    return sorted(groups.values(), key=lambda g: g[0])


def neighbourhood(n: int, edges: np.ndarray) -> Neighbourhood:
    """CSR neighbour lists of an (E, 3) array of undirected edges [i, j, weight] over robot indices."""
    edges = np.asarray(edges, dtype=np.float64).reshape(-1, 3)
    return Neighbourhood.from_edges(n, edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64), edges[:, 2])


def ring_lattice(n: int, half_degree: int) -> np.ndarray:
    """Edges (E, 2) of a ring lattice: node i linked to i+1 .. i+half_degree (mod n), no duplicates."""
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    half_degree = min(half_degree, (n - 1) // 2) or 1
    i = np.repeat(np.arange(n), half_degree)
    j = (i + np.tile(np.arange(1, half_degree + 1), n)) % n
    pairs = np.unique(np.sort(np.stack([i, j], axis=1), axis=1), axis=0)
    return pairs[pairs[:, 0] != pairs[:, 1]]
