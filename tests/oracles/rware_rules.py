"""rware's conflict rule written out literally, one robot at a time (slow): the reference warehouse.rware.world.resolve
is checked against, and the judge of whether a step was a tie (two equally long branches into one cell, which
rware settles by networkx's traversal order and we by TIE_RULE)."""
from __future__ import annotations


def reference_moves(starts, targets, moving) -> tuple[set[int], bool]:
    """(the robots that move, whether the step had a tie) for one env: robot i stands on cell starts[i] and asks
    for targets[i]; moving[i] says it asks to move (else it stays, an edge to its own cell)."""
    robot_at = {cell: i for i, cell in enumerate(starts)}
    goes_to = {starts[i]: (targets[i] if moving[i] else starts[i]) for i in range(len(starts))}
    moved, tie = set(), False
    for part in _parts(goes_to):
        cycle = _cycle(part, goes_to)
        if cycle is not None:
            if len(cycle) != 2:  # a swap cannot happen; a robot that stays (a cycle of one) keeps its cell
                moved |= {robot_at[c] for c in cycle if moving[robot_at[c]]}
            continue
        chain, part_tie = _longest_chain(part, goes_to, robot_at)
        moved |= set(chain)
        tie = tie or part_tie
    return moved, tie


def _parts(goes_to: dict) -> list[set]:
    """The weakly connected parts of the graph cell -> cell."""
    neighbours: dict = {}
    for a, b in goes_to.items():
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    seen, parts = set(), []
    for start in neighbours:
        if start in seen:
            continue
        part, todo = set(), [start]
        while todo:
            cell = todo.pop()
            if cell not in part:
                part.add(cell)
                todo.extend(neighbours[cell] - part)
        seen |= part
        parts.append(part)
    return parts


def _cycle(part: set, goes_to: dict) -> list | None:
    """The cycle of a part (each cell leads to at most one: a part holds at most one), or None."""
    for start in part:
        path, cell = [], start
        while cell in goes_to and cell not in path:
            path.append(cell)
            cell = goes_to[cell]
        if cell in path:
            return path[path.index(cell):]
    return None


def _longest_chain(part: set, goes_to: dict, robot_at: dict) -> tuple[list[int], bool]:
    """The robots of the longest chain into the part's free cell, the lower-numbered robot's branch where two
    are equally long (TIE_RULE), and whether that happened."""
    comes_from: dict = {}
    for cell in part:
        if cell in goes_to:
            comes_from.setdefault(goes_to[cell], []).append(cell)

    def height(cell):  # the robots of the longest chain ending at the robot on `cell`
        return 1 + max((height(c) for c in comes_from.get(cell, [])), default=0)

    free = next(c for c in part if c not in goes_to)
    chain, cell, tie = [], free, False
    while comes_from.get(cell):
        options = sorted(comes_from[cell], key=lambda c: (-height(c), robot_at[c]))
        tie = tie or (len(options) > 1 and height(options[0]) == height(options[1]))
        cell = options[0]
        chain.append(robot_at[cell])
    return chain, tie
