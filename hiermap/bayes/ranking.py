"""Reading the topological posterior (thesis §3.5.4): the best mapped nodes and the claim's mass.

Shared by the vehicle's own filter (`bayes.filter`) and the cross-vehicle localizer
(`fleet.localizer`), whose posteriors have the same layout p = [T^0, node 0 .. node n-1].
"""

from __future__ import annotations

import numpy as np

from hiermap.types import NodeProb


def rank_nodes(p: np.ndarray, top_k: int) -> tuple[int, tuple[NodeProb, ...], float]:
    """(MAP node, its top-k nodes best first (ties by node id), the mass of MAP ± 1 node).

    p: (n + 1,) normalised posterior [T^0, nodes], n >= 1; top_k >= 1. The mass of the MAP node and
    its two chain neighbours is the confidence the filters start from (a claim one node off is the
    same place)."""
    n = p.shape[0] - 1
    k = min(top_k, n)
    part = np.argpartition(-p[1:], k - 1)[:k] if n > k else np.arange(n)
    order = part[np.lexsort((part, -p[1 + part]))]
    topk = tuple(NodeProb(int(i), float(p[1 + i])) for i in order)
    best = int(order[0])
    return best, topk, float(p[1 + max(0, best - 1): 1 + min(n, best + 2)].sum())
