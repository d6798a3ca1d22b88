"""Subscription tree: topic filters stored by level, so matching a topic costs by its levels, not by
the number of filters (spec 4.7 rules: '+' one level, '#' this level and below, '$' topics not matched
by a leading wildcard)."""

from __future__ import annotations


class _Node:
    __slots__ = ("children", "subs", "hash_subs")

    def __init__(self) -> None:
        self.children: dict[str, _Node] = {}  # level text (or "+") -> node
        self.subs: dict[str, int] = {}  # filters ending here: client id -> QoS
        self.hash_subs: dict[str, int] = {}  # filters ending in "/#" below here: client id -> QoS

    def empty(self) -> bool:
        return not (self.children or self.subs or self.hash_subs)


class SubscriptionTree:
    """Filters -> {client id: granted QoS}, matched level by level."""

    def __init__(self) -> None:
        self._root = _Node()
        self._count = 0

    def add(self, topic_filter: str, client_id: str, qos: int) -> None:
        """Add or replace one client's subscription to a (valid) filter."""
        node = self._root
        levels = topic_filter.split("/")
        hash_end = levels[-1] == "#"
        if hash_end:
            levels.pop()
        for level in levels:
            nxt = node.children.get(level)
            if nxt is None:
                nxt = node.children[level] = _Node()
            node = nxt
        table = node.hash_subs if hash_end else node.subs
        if client_id not in table:
            self._count += 1
        table[client_id] = qos

    def remove(self, topic_filter: str, client_id: str) -> bool:
        """Remove a subscription (pruning empty nodes); True when it existed."""
        levels = topic_filter.split("/")
        hash_end = levels[-1] == "#"
        if hash_end:
            levels.pop()
        path = [self._root]
        for level in levels:
            nxt = path[-1].children.get(level)
            if nxt is None:
                return False
            path.append(nxt)
        table = path[-1].hash_subs if hash_end else path[-1].subs
        if table.pop(client_id, None) is None:
            return False
        self._count -= 1
        for i in range(len(levels), 0, -1):
            if not path[i].empty():
                break
            del path[i - 1].children[levels[i - 1]]
        return True

    def match(self, topic: str) -> dict[str, int]:
        """Client id -> the maximum QoS over its filters matching ``topic``."""
        out: dict[str, int] = {}
        levels = topic.split("/")
        n = len(levels)
        dollar = topic.startswith("$")
        stack = [(self._root, 0)]
        while stack:
            node, i = stack.pop()
            if node.hash_subs and not (dollar and i == 0):
                _merge(out, node.hash_subs)  # "a/#" matches "a" and everything below it
            if i == n:
                if node.subs:
                    _merge(out, node.subs)
                continue
            children = node.children
            if not children:
                continue
            exact = children.get(levels[i])
            if exact is not None:
                stack.append((exact, i + 1))
            if not (dollar and i == 0):
                plus = children.get("+")
                if plus is not None:
                    stack.append((plus, i + 1))
        return out

    def __len__(self) -> int:
        return self._count


def _merge(out: dict[str, int], subs: dict[str, int]) -> None:
    for cid, q in subs.items():
        if out.get(cid, -1) < q:
            out[cid] = q
