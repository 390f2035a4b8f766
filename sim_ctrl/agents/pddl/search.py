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
  (they depend only on the state): a state expanded was valued as a
  successor before, and its relaxed plan (which gives the value) is kept.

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
        self.depth = 16
        """Cost buckets a forward pass starts with (grows to the largest cost seen)."""
        self.zeros = [0] * len(task.pre)
        self.unreached = [INFINITY] * (facts + 1)
        self.no_achiever = [-1] * (facts + 1)
        self.goal_flags = bytearray(facts + 1)
        for goal in task.goals:
            self.goal_flags[goal] = 1
        Values = dict[frozenset[int], tuple[float, frozenset[int] | None]]
        self.with_start: Values = {}
        """State to its value and relaxed plan, with "start" queued (pyperplan's `__call__`)."""
        self.without_start: Values = self.with_start if not precondition_of[self.start] else {}
        """The same without "start" (`calc_h_with_plan`): one table when no operator lacks
        preconditions, since "start" then expands nothing and the passes are the same."""

    def _forward(self, state: frozenset[int], with_start: bool) -> tuple[list[float], list[int]]:
        """Distances and cheapest achievers after the forward pass from `state`.

        pyperplan's loop pops a fact, counts it if it is a goal, expands it
        unless it was expanded before, and stops once every goal has been
        popped: a fact popped again was counted and expanded the first time,
        so it is skipped here, and the count is checked after a goal's expansion.
        """
        distance = self.unreached[:]
        achiever = self.no_achiever[:]
        remaining = len(self.goals)
        first = sorted(state)
        for fact in first:
            distance[fact] = 0
        if not remaining:
            return distance, achiever
        if with_start:
            first.insert(0, self.start)
        counter = self.counters[:]
        cost_so_far = self.zeros[:]
        expanded = bytearray(len(distance))
        goal_flags, precondition_of, add = self.goal_flags, self.precondition_of, self.add
        buckets = [first]
        buckets += [[] for _ in range(self.depth)]
        top = len(buckets)
        level = 0
        while level < top:
            for fact in buckets[level]:
                if expanded[fact]:
                    continue
                expanded[fact] = 1
                for op in precondition_of[fact]:
                    total = cost_so_far[op] + level
                    if counter[op] > 1:  # preconditions left to expand
                        counter[op] -= 1
                        cost_so_far[op] = total
                        continue
                    cost = total + 1
                    for effect in add[op]:
                        if cost < distance[effect]:
                            distance[effect] = cost
                            achiever[effect] = op
                            if cost >= top:
                                buckets += [[] for _ in range(cost + 1 - top)]
                                top = self.depth = cost + 1
                            buckets[cost].append(effect)
                if goal_flags[fact]:
                    remaining -= 1
                    if not remaining:
                        return distance, achiever
            level += 1
        return distance, achiever

    def _relaxed_plan(
        self, distance: list[float], achiever: list[int]
    ) -> tuple[float, frozenset[int] | None]:
        """The FF value and the relaxed plan's operators (OrderedFF's backward pass)."""
        goals = self.goals
        for goal in goals:
            if distance[goal] == INFINITY:
                return INFINITY, None
        plan: set[int] = set()
        queue = list(goals)
        closed = self.goal_flags[:]
        pre = self.pre
        while queue:
            op = achiever[queue.pop()]
            if op >= 0 and op not in plan:
                for fact in pre[op]:
                    if not closed[fact]:
                        queue.append(fact)
                        closed[fact] = 1
                plan.add(op)
        return len(plan), frozenset(plan)

    def value(self, state: frozenset[int]) -> float:
        """The FF value of `state` (the forward pass queues "start")."""
        known = self.with_start.get(state)
        if known is None:
            known = self.with_start[state] = self._relaxed_plan(*self._forward(state, True))
        return known[0]

    def value_and_plan(self, state: frozenset[int]) -> tuple[float, frozenset[int] | None]:
        """The FF value and relaxed plan of `state` (no "start", as pyperplan's)."""
        known = self.without_start.get(state)
        if known is None:
            known = self.without_start[state] = self._relaxed_plan(*self._forward(state, False))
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
