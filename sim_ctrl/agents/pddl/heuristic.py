"""The FF heuristic with tie-breaking that does not follow the string hash seed.

`planner.Planner` uses `OrderedFF` (heuristic name "hff") with pyperplan's
searches; for its default search (greedy best-first) it runs
`search.FastFF`, the same values and relaxed plans computed faster, which
tests/test_pddl_fast.py compares with this class. pyperplan's own
`hFFHeuristic` iterates sets and frozensets of fact strings: the facts of a
state, an operator's add effects, the goals. Facts of equal distance are
queued in that order, and the first achiever found for a fact is the one its
relaxed plan keeps, so two processes with different PYTHONHASHSEED could
prefer different operators and play different games from the same game seed.

`OrderedFF` is the same heuristic (the same values and the same forward and
backward passes on pyperplan's `RelaxedFact` and `RelaxedOperator`) with
every such iteration in sorted order: facts by name, operators by name, add
effects and preconditions sorted. Its plans depend only on the problem.
"""

from __future__ import annotations

import heapq
from typing import Any

from pyperplan.heuristics.relaxation import RelaxedFact, RelaxedOperator, hFFHeuristic

INFINITY = float("inf")


class OrderedFF(hFFHeuristic):
    """hFF whose ties are broken in sorted order of fact and operator names.

    Args:
        task: A grounded pyperplan `Task`.
    """

    def __init__(self, task: Any) -> None:
        # Not super().__init__: it builds the same structures in set order.
        self.eval = sum
        self.goals = task.goals
        self.goal_order = tuple(sorted(task.goals))
        self.init = task.initial_state
        self.tie_breaker = 0
        self.start_state = RelaxedFact("start")
        self.facts = {fact: RelaxedFact(fact) for fact in sorted(task.facts)}
        self.fact_order = list(self.facts.values())
        self.operators = []
        for op in sorted(task.operators, key=lambda operator: operator.name):
            relaxed = RelaxedOperator(
                op.name, tuple(sorted(op.preconditions)), tuple(sorted(op.add_effects))
            )
            self.operators.append(relaxed)
            for fact in relaxed.preconditions:
                self.facts[fact].precondition_of.append(relaxed)
            if not relaxed.preconditions:
                self.start_state.precondition_of.append(relaxed)

    def _forward(self, state: frozenset[str], with_start: bool) -> None:
        """Reset the distances and run the forward (Dijkstra) pass from `state`.

        The state's facts enter the queue in name order (distance 0, each with
        the next tie-breaker), so the queue is a sorted list: a valid heap.
        """
        heap: list[tuple[float, int, RelaxedFact]] = []
        start = self.start_state
        start.expanded = False
        start.cheapest_achiever = None
        start.sa_set = None
        start.distance = INFINITY
        if with_start:
            heap.append((0, self.tie_breaker, start))
            self.tie_breaker += 1
        for fact in self.fact_order:
            fact.expanded = False
            fact.cheapest_achiever = None
            if fact.name in state:
                fact.distance = 0
                fact.sa_set = set()
                heap.append((0, self.tie_breaker, fact))
                self.tie_breaker += 1
            else:
                fact.sa_set = None
                fact.distance = INFINITY
        for operator in self.operators:
            operator.counter = len(operator.preconditions)
        heapq.heapify(heap)  # already ordered; cheap
        self.dijkstra(heap)

    def __call__(self, node: Any) -> float:
        self._forward(node.state, with_start=True)
        value: float = self.calc_goal_h()
        return value

    def calc_h_with_plan(self, node: Any) -> tuple[float, set[str] | None]:
        # pyperplan's version queues no start state here; neither do we.
        self._forward(node.state, with_start=False)
        value, plan = self.calc_goal_h(True)
        return value, plan

    def calc_goal_h(self, return_relaxed_plan: bool = False) -> Any:
        """The FF value (and with `return_relaxed_plan` the relaxed plan's operator names)."""
        if self.eval([self.facts[fact].distance for fact in self.goal_order]) == INFINITY:
            return (INFINITY, None) if return_relaxed_plan else INFINITY
        relaxed_plan: set[str] = set()
        queue = [self.facts[goal] for goal in self.goal_order]
        closed = set(self.goal_order)
        while queue:
            fact = queue.pop()
            achiever = fact.cheapest_achiever
            if achiever is not None and achiever.name not in relaxed_plan:
                for pre in achiever.preconditions:
                    if pre not in closed:
                        queue.append(self.facts[pre])
                        closed.add(pre)
                relaxed_plan.add(achiever.name)
        if return_relaxed_plan:
            return len(relaxed_plan), relaxed_plan
        return len(relaxed_plan)
