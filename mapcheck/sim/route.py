"""The ego's route planner: which lanelets a simulated drive follows.

``RoutePlanner`` picks a focus intersection (most stop-line approaches), plans ``passes`` arrivals through it,
each from the next approach, then heads for the nearest unvisited controlled intersections; it extends the
ego's ``LanePath`` over lanelet successors and starts a new segment upstream of the next target where the lanes
end or the next pass cannot be reached.
"""

from __future__ import annotations

import numpy as np

from mapcheck.errors import MapError
from mapcheck.sim.lanes import LaneGraph, LanePath


class RoutePlanner:
    """Extends the ego's path: through the focus intersection ``passes`` times, then controlled ones nearby.

    On an open map (lanelet chains that end) the route ends where it must, the drive stops there and a new
    segment starts upstream of the next target: this is how passes from other approaches are reached when no
    lane route links them. ``segments`` counts the starts.
    """

    def __init__(self, graph: LaneGraph, rng: np.random.Generator, passes: int) -> None:
        if not graph.centerlines:
            raise MapError("the map has no road lanelets to drive on", hint="pass a map with road lanelets")
        self.graph = graph
        self.rng = rng
        self.approaches: dict[str, list[int]] = {}
        for lid, c in sorted(graph.controls.items()):
            self.approaches.setdefault(c.intersection_id, []).append(lid)
        self.live = _reaching(graph, set(graph.controls))  # lanelets from which some stop line can be reached
        self.focus = ""
        self.plan: list[int] = []
        if self.approaches:
            names = sorted(self.approaches, key=lambda k: (-len(self.approaches[k]), k))
            top = [n for n in names if len(self.approaches[n]) == len(self.approaches[names[0]])]
            self.focus = top[int(rng.integers(len(top)))]
            order = list(self.approaches[self.focus])
            rng.shuffle(order)
            self.plan = [order[i % len(order)] for i in range(passes)]
        self.visited: set[str] = set()
        self.segments = 0
        self.focus_stop_lines = {graph.controls[lid].stop_line_id for lid in self.approaches.get(self.focus, [])}

    def _pick(self, options: list[int] | tuple[int, ...]) -> int:
        return options[int(self.rng.integers(len(options)))]

    def start(self) -> LanePath:
        """A new segment: a path starting 60-150 m upstream of the next target approach."""
        self.segments += 1
        if self.plan:
            target: int | None = self.plan.pop(0)
        else:
            unvisited = [lid for iid, lids in self.approaches.items() if iid not in self.visited for lid in lids]
            everyone = [lid for lids in self.approaches.values() for lid in lids]
            pool = unvisited or everyone
            target = self._pick(pool) if pool else None
        lid = target if target is not None else self._pick(sorted(self.graph.centerlines))
        chain = [lid]
        run = self.graph.lengths[lid]
        while run < 60.0 + 90.0 * float(self.rng.random()):
            pred = [p for p in self.graph.predecessors.get(chain[-1], ()) if p not in chain]
            if not pred:
                break
            chain.append(self._pick(pred))
            run += self.graph.lengths[chain[-1]]
        chain.reverse()
        path = LanePath(self.graph, chain[0])
        for c in chain[1:]:
            path.extend(c)
        self._through(path)
        return path

    def _through(self, path: LanePath) -> None:
        """Mark a reached approach visited and continue one lanelet (towards more stop lines if possible)."""
        ctrl = self.graph.controls.get(path.lanelets[-1])
        if ctrl is not None:
            self.visited.add(ctrl.intersection_id)
        succ = self.graph.successors.get(path.lanelets[-1], ())
        if not succ:
            path.closed = True
            return
        live = [s for s in succ if s in self.live or s in self.graph.controls]
        path.extend(self._pick(live or list(succ)))

    def extend(self, path: LanePath) -> None:
        """Append the route to the next target; close the path where no lane route goes on."""
        if path.closed:
            return
        last = path.lanelets[-1]
        route: list[int] | None = None
        if self.plan:
            route = self.graph.shortest_path(last, {self.plan[0]})
            if route is None:  # the next pass needs a new segment: end this one a lanelet later
                self._through(path)
                path.closed = True
                return
            self.plan.pop(0)
        elif self.approaches:
            goals = {lid for iid, lids in self.approaches.items() if iid not in self.visited for lid in lids}
            route = self.graph.shortest_path(last, goals) if goals else None
            if route is None:
                route = self.graph.shortest_path(last, {lid for lids in self.approaches.values() for lid in lids})
        if route is None:
            self._through(path)  # wander on
            return
        for lid in route[1:]:
            path.extend(lid)
        self._through(path)


def _reaching(graph: LaneGraph, goals: set[int]) -> set[int]:
    """Lanelets from which some goal is reachable in one or more steps."""
    seen: set[int] = set()
    stack = [p for g in goals for p in graph.predecessors.get(g, ())]
    while stack:
        u = stack.pop()
        if u in seen:
            continue
        seen.add(u)
        stack.extend(graph.predecessors.get(u, ()))
    return seen
