"""Greedy best-first search with the FF heuristic on a `GroundTask`, fast.

`planner.Planner` calls `greedy_best_first` for the agent's setup ("gbf"
with "hff"). It finds the plan pyperplan's `greedy_best_first_search` with
preferred operators (``use_relaxed_plan``) and `heuristic.OrderedFF` finds
on the same task, step for step: the same open list order (heuristic value,
then insertion), the same successors in operator name order, the same FF
values and relaxed plans with the same tie-breaking. What differs is only
how it is computed:

- facts and operators are numbers (`grounding.GroundTask`), states
  frozensets of them;
- the forward pass is Dijkstra with a bucket queue: costs are whole
  numbers and every new cost exceeds the one being expanded, so buckets
  filled in push order pop exactly in the (distance, tie-breaker) order of
  pyperplan's heap; an operator adds up its preconditions' distances as
  they are expanded (they are final then) instead of summing them again;
- a state's heuristic value and relaxed plan are computed once per search
  (they depend only on the state).

Nothing here iterates a set of strings, so plans do not depend on the
string hash seed either.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence

from sim_ctrl.agents.pddl.grounding import GroundTask

INFINITY = float("inf")


class FastFF:
    """`heuristic.OrderedFF` on numbered facts and operators.

    Args:
        task: The grounded task.
    """

    def __init__(self, task: GroundTask) -> None:
        facts = len(task.facts)
        self.start = facts
        """The "start" pseudo-fact (the last slot), precondition of operators without any."""
        precondition_of: list[list[int]] = [[] for _ in range(facts + 1)]
        for op, pre in enumerate(task.pre):
            for fact in pre:
                precondition_of[fact].append(op)
            if not pre:
                precondition_of[self.start].append(op)
        self.precondition_of = [tuple(ops) for ops in precondition_of]
        self.pre = task.pre
        self.add = task.add
        self.goals = task.goals
        self.counters = [len(pre) for pre in task.pre]
        self.zeros = [0] * len(task.pre)
        self.unreached = [INFINITY] * (facts + 1)
        self.no_achiever = [-1] * (facts + 1)
        self.goal_flags = bytearray(facts + 1)
        for goal in task.goals:
            self.goal_flags[goal] = 1
        self.with_start: dict[frozenset[int], float] = {}
        self.with_plan: dict[frozenset[int], tuple[float, frozenset[int] | None]] = {}
        self.same_passes = not precondition_of[self.start]
        """No operator without preconditions: queuing "start" changes nothing."""

    def _forward(self, state: frozenset[int], with_start: bool) -> tuple[list[float], list[int]]:
        """Distances and cheapest achievers after the forward pass from `state`."""
        distance = self.unreached[:]
        achiever = self.no_achiever[:]
        counter = self.counters[:]
        cost_so_far = self.zeros[:]
        expanded = bytearray(len(distance))
        pending = self.goal_flags[:]
        remaining = len(self.goals)
        first = sorted(state)
        for fact in first:
            distance[fact] = 0
        if with_start:
            first.insert(0, self.start)
        buckets = [first]
        if not remaining:
            return distance, achiever
        precondition_of, add = self.precondition_of, self.add
        level = 0
        while level < len(buckets):
            for fact in buckets[level]:
                if pending[fact]:
                    pending[fact] = 0
                    remaining -= 1
                if not expanded[fact]:
                    expanded[fact] = 1
                    for op in precondition_of[fact]:
                        left = counter[op] - 1
                        counter[op] = left
                        total = cost_so_far[op] + level
                        cost_so_far[op] = total
                        if left <= 0:
                            cost = total + 1
                            for effect in add[op]:
                                if cost < distance[effect]:
                                    distance[effect] = cost
                                    achiever[effect] = op
                                    while len(buckets) <= cost:
                                        buckets.append([])
                                    buckets[cost].append(effect)
                if not remaining:
                    return distance, achiever
            level += 1
        return distance, achiever

    def _relaxed_plan(
        self, distance: list[float], achiever: list[int]
    ) -> tuple[float, frozenset[int] | None]:
        """The FF value and the relaxed plan's operators (OrderedFF's backward pass)."""
        goals = self.goals
        if sum(distance[goal] for goal in goals) == INFINITY:
            return INFINITY, None
        plan: set[int] = set()
        queue = list(goals)
        closed = set(goals)
        pre = self.pre
        while queue:
            op = achiever[queue.pop()]
            if op >= 0 and op not in plan:
                for fact in pre[op]:
                    if fact not in closed:
                        queue.append(fact)
                        closed.add(fact)
                plan.add(op)
        return len(plan), frozenset(plan)

    def value(self, state: frozenset[int]) -> float:
        """The FF value of `state` (the forward pass queues "start")."""
        known = self.with_start.get(state)
        if known is not None:
            return known
        if self.same_passes and state in self.with_plan:
            return self.with_plan[state][0]
        value = self._relaxed_plan(*self._forward(state, with_start=True))[0]
        self.with_start[state] = value
        return value

    def value_and_plan(self, state: frozenset[int]) -> tuple[float, frozenset[int] | None]:
        """The FF value and relaxed plan of `state` (no "start", as pyperplan's)."""
        known = self.with_plan.get(state)
        if known is None:
            known = self.with_plan[state] = self._relaxed_plan(
                *self._forward(state, with_start=False)
            )
        return known


class _Node:
    __slots__ = ("g", "op", "parent", "state")

    def __init__(self, state: frozenset[int], parent: _Node | None, op: int, g: int) -> None:
        self.state = state
        self.parent = parent
        self.op = op
        self.g = g


def greedy_best_first(task: GroundTask) -> list[int] | None:
    """The plan (operator numbers) pyperplan's GBFS with preferred operators finds, or None.

    Args:
        task: The grounded task.
    """
    heuristic = FastFF(task)
    pre = [frozenset(p) for p in task.pre]
    add = [frozenset(a) for a in task.add]
    delete = [frozenset(d) for d in task.delete]
    operators = range(len(pre))
    goals = frozenset(task.goals)
    root = _Node(task.init, None, -1, 0)
    value = heuristic.value(root.state)
    open_list: list[tuple[float, int, _Node]] = [(value, 0, root)]
    cost = {root.state: 0}
    tie = 0
    while open_list:
        _value, _tie, node = heapq.heappop(open_list)
        state = node.state
        if cost[state] != node.g:
            continue
        if goals <= state:
            return _solution(node)
        preferred = heuristic.value_and_plan(state)[1]
        g = node.g + 1
        for op in operators:
            if not pre[op] <= state or (preferred and op not in preferred):
                continue
            successor = (state - delete[op]) | add[op]
            value = heuristic.value(successor)
            if value == INFINITY:
                continue
            if g < cost.get(successor, INFINITY):
                tie += 1
                heapq.heappush(open_list, (value, tie, _Node(successor, node, op, g)))
                cost[successor] = g
    return None


def _solution(node: _Node) -> list[int]:
    ops: list[int] = []
    walk: _Node | None = node
    while walk is not None and walk.parent is not None:
        ops.append(walk.op)
        walk = walk.parent
    ops.reverse()
    return ops


def operator_names(task: GroundTask, plan: Sequence[int]) -> list[str]:
    return [task.names[op] for op in plan]
