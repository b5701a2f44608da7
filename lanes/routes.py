"""Routes through a directed graph of lanes: the lane tokens of a map or a network.

A route is a simple path along successors from an entry (a lane no lane leads into) to an
exit (a lane that leads nowhere), or to where every successor is already on the path, so
that a ring is gone round at most once. Lanes on no such route (a ring without an entry)
start routes of their own, so every lane lies on a route. The lanelet2 maps
(``lanes.lanelet2.lanelet_routes``) and the SUMO networks (``lanes.sumo_net.sumo_routes``)
share this one definition, which is what lets a model trained on one read the other.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from typing import TypeVar

K = TypeVar("K", bound=Hashable)


def simple_routes(
    lanes: Sequence[K],
    successors: Mapping[K, Sequence[K]],
    *,
    max_routes: int,
    too_many: str,
) -> list[tuple[K, ...]]:
    """Every route through the graph (module doc), depth-first from the entries in the
    order of ``lanes``, successors in their given order; ``ValueError(too_many)`` past
    ``max_routes``."""
    has_pred = {s for succ in successors.values() for s in succ}
    routes: list[tuple[K, ...]] = []
    covered: set[K] = set()

    def walk(start: K) -> None:
        stack: list[tuple[K, ...]] = [(start,)]
        while stack:
            path = stack.pop()
            nxt = [s for s in successors.get(path[-1], ()) if s not in path]
            if not nxt:
                routes.append(path)
                covered.update(path)
                if len(routes) > max_routes:
                    raise ValueError(too_many)
                continue
            stack.extend((*path, s) for s in reversed(nxt))

    for lane in lanes:
        if lane not in has_pred:
            walk(lane)
    for lane in lanes:
        if lane not in covered:
            walk(lane)
    return routes
