"""The topology file: parse, substitute launch variables, validate, and find a node's components.

A topology is TOML::

    broker = "mqtt://127.0.0.1:1883"        # every node's bus
    [vars]
    cam_source = "webcam"                    # defaults; `ferhal run ... --set cam_source=pepper`
    [nodes.pc-a]
    description = "the application manager"
    [[nodes.pc-a.forward]]
    from = "ferhal/frames/${cam_source}"
    to = "ferhal/frames/esr9"
    resize = [320, 240]

Component kinds and their fields are the data table ``schema.toml``. Everything is checked
before anything starts: unknown nodes, fields and variables, wrong types, missing fields and
cycles of forwards are :class:`~ferhal.ConfigError` naming the file, the node and the field.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

from ferhal.errors import ConfigError

_NAME_RE = re.compile(r"[a-z0-9_.\-]{1,32}")
_VAR_RE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
_TOP_KEYS = {"broker", "vars", "nodes", "name", "description"}
_NODE_KEYS = {"description", "host"}
#: a topology file is a few KB; anything this big is a mistake (or an attack), not a deployment
MAX_FILE_BYTES = 1 << 20
#: tables and arrays nested deeper than this are refused (a real topology needs about 4)
MAX_DEPTH = 16


def _load_schema() -> dict[str, dict[str, dict[str, Any]]]:
    text = (files("ferhal.topology") / "schema.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


SCHEMA = _load_schema()
KINDS = tuple(SCHEMA)


@dataclass(frozen=True)
class Component:
    """One thing a node runs: a camera, forward, FER runner, manager, driver, broker or mock."""

    kind: str
    index: int
    node: str
    options: dict[str, Any]

    @property
    def label(self) -> str:
        """A name for logs and errors, e.g. ``pc-a/forward#2``."""
        return f"{self.node}/{self.kind}#{self.index + 1}"

    def __getitem__(self, key: str) -> Any:
        return self.options[key]

    def get(self, key: str, default: Any = None) -> Any:
        """An option, or ``default`` when unset (None)."""
        v = self.options.get(key)
        return default if v is None else v


@dataclass(frozen=True)
class Node:
    """One machine's role in the deployment."""

    name: str
    description: str
    components: tuple[Component, ...]

    def of_kind(self, kind: str) -> list[Component]:
        """This node's active components of one kind, in file order."""
        return [c for c in self.components if c.kind == kind]


@dataclass(frozen=True)
class Topology:
    """A validated deployment, with launch variables applied and inactive components left out."""

    path: str
    name: str
    broker: str
    variables: dict[str, str]
    nodes: dict[str, Node] = field(default_factory=dict)

    def node(self, name: str) -> Node:
        """The node called ``name``; a ConfigError listing the known ones otherwise."""
        try:
            return self.nodes[name]
        except KeyError:
            known = ", ".join(self.nodes) or "none"
            raise ConfigError(f"{self.path}: unknown node {name!r}; the nodes are: {known}") from None

    def components(self, kind: str | None = None) -> list[Component]:
        """Every active component of the deployment (of one kind, if given)."""
        return [c for n in self.nodes.values() for c in n.components if kind is None or c.kind == kind]


# --------------------------------------------------------------------------- parsing

def load_topology(path: str | Path, overrides: dict[str, str] | None = None) -> Topology:
    """Read and validate a topology file; ``overrides`` are the ``--set name=value`` variables."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read topology {p}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_FILE_BYTES >> 20} MiB: not a topology file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return parse_topology(text, str(p), overrides)


def parse_set_options(items: list[str]) -> dict[str, str]:
    """``["a=b", "c=d"]`` from ``--set`` flags as a dict; a ConfigError for items without ``=``."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--set {item!r}: expected NAME=VALUE")
        out[name.strip()] = value.strip()
    return out


def parse_topology(text: str, path: str = "<topology>", overrides: dict[str, str] | None = None) -> Topology:
    """Validate a topology given as TOML text (see the module docstring for the format)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise ConfigError(f"{path}: tables or arrays nested too deeply (more than {MAX_DEPTH} levels)") from None
    _check_depth(raw, path)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    broker = raw.get("broker", "mqtt://127.0.0.1:1883")
    if not isinstance(broker, str):
        raise ConfigError(f"{path}: broker = {broker!r}: must be a URL string")
    variables = _variables(raw.get("vars", {}), overrides or {}, path)
    nodes_raw = raw.get("nodes")
    if not isinstance(nodes_raw, dict) or not nodes_raw:
        raise ConfigError(f"{path}: missing [nodes.<name>] tables: a topology needs at least one node")
    nodes: dict[str, Node] = {}
    for name, body in nodes_raw.items():
        nodes[name] = _node(name, body, variables, path)
    broker = _substitute(broker, variables, f"{path}: broker")
    check_broker_url(broker, f"{path}: broker")
    topo = Topology(
        path=path,
        name=str(raw.get("name", Path(path).stem)),
        broker=broker,
        variables=variables,
        nodes=nodes,
    )
    _check_forward_cycles(topo)
    return topo


def _check_depth(value: Any, path: str) -> None:
    """Refuse tables and arrays nested more than MAX_DEPTH levels (checked without recursion)."""
    stack = [(value, 0)]
    while stack:
        v, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ConfigError(f"{path}: tables or arrays nested too deeply (more than {MAX_DEPTH} levels)")
        if isinstance(v, dict):
            stack.extend((x, depth + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, depth + 1) for x in v)


def check_broker_url(url: str, where: str) -> str:
    """A broker URL as the bus client accepts it (mqtt:// or mqtts://); a ConfigError naming ``where``."""
    from ferhal.bus.url import parse_url

    try:
        parse_url(url)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return url


def _variables(declared: Any, overrides: dict[str, str], path: str) -> dict[str, str]:
    if not isinstance(declared, dict):
        raise ConfigError(f"{path}: [vars] must be a table of name = default value")
    out = {}
    for k, v in declared.items():
        if isinstance(v, bool | dict | list):
            raise ConfigError(f"{path}: vars.{k} = {v!r}: a variable's default must be a string or number")
        out[k] = str(v)
    for k, v in overrides.items():
        if k not in out:
            known = ", ".join(sorted(out)) or "none"
            raise ConfigError(f"--set {k}={v}: {path} declares no variable {k!r} (declared: {known})")
        out[k] = v
    return out


def _substitute(value: Any, variables: dict[str, str], where: str) -> Any:
    """Replace ``${name}`` in strings, recursively through lists and tables."""
    if isinstance(value, str):
        def repl(m: re.Match[str]) -> str:
            name = m.group(1)
            if name not in variables:
                known = ", ".join(sorted(variables)) or "none"
                raise ConfigError(f"{where}: unknown variable ${{{name}}} (declared in [vars]: {known})")
            return variables[name]

        return _VAR_RE.sub(repl, value)
    if isinstance(value, list):
        return [_substitute(v, variables, where) for v in value]
    if isinstance(value, dict):
        return {k: _substitute(v, variables, f"{where}.{k}") for k, v in value.items()}
    return value


def _node(name: str, body: Any, variables: dict[str, str], path: str) -> Node:
    where = f"{path}: node {name!r}"
    if not _NAME_RE.fullmatch(name):
        raise ConfigError(f"{where}: node names are 1..32 characters of [a-z0-9_.-] (e.g. pc-a for PC:A)")
    if not isinstance(body, dict):
        raise ConfigError(f"{where}: must be a table")
    comps: list[Component] = []
    for key, value in body.items():
        if key in _NODE_KEYS:
            continue
        if key not in SCHEMA:
            raise ConfigError(
                f"{where}: unknown key {key!r}; components are {', '.join(KINDS)} (and description, host)"
            )
        items = value if isinstance(value, list) else [value]
        for i, item in enumerate(items):
            label = f"{where}, {key} #{i + 1}"
            if not isinstance(item, dict):
                raise ConfigError(f"{label}: must be a table")
            opts = _component_options(key, _substitute(item, variables, label), label)
            if _active(opts.get("when"), variables, label):
                comps.append(Component(kind=key, index=i, node=name, options=opts))
    return Node(name=name, description=str(body.get("description", "")), components=tuple(comps))


def _component_options(kind: str, item: dict[str, Any], label: str) -> dict[str, Any]:
    spec = SCHEMA[kind]
    unknown = set(item) - set(spec)
    if unknown:
        raise ConfigError(f"{label}: unknown field(s) {sorted(unknown)}; {kind} takes {', '.join(spec)}")
    out: dict[str, Any] = {}
    for fname, fspec in spec.items():
        if fname not in item:
            if fspec.get("required"):
                raise ConfigError(f"{label}: missing required field {fname!r}")
            out[fname] = fspec.get("default")
            continue
        out[fname] = _typed(item[fname], fspec, f"{label}: {fname}")
    return out


def _typed(v: Any, fspec: dict[str, Any], where: str) -> Any:
    t = fspec["type"]
    ok: bool
    if t in ("int", "float") and isinstance(v, str):
        try:  # a ${variable} substituted into a number field
            v = int(v) if t == "int" else float(v)
        except ValueError:
            raise ConfigError(f"{where} = {v!r}: must be a {t}") from None
    if t == "str":
        ok = isinstance(v, str)
    elif t == "int":
        ok = isinstance(v, int) and not isinstance(v, bool)
    elif t == "float":
        ok = isinstance(v, int | float) and not isinstance(v, bool)
        v = float(v) if ok else v
    elif t == "bool":
        ok = isinstance(v, bool)
    elif t == "size":
        if isinstance(v, list):  # ${variables} substituted into a size give digit strings
            v = [int(x) if isinstance(x, str) and x.isdigit() else x for x in v]
        ok = (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and
                                                           1 <= x <= 16384 for x in v))
        v = tuple(v) if ok else v
    elif t == "topics":
        if isinstance(v, str):
            v = [v]
        ok = isinstance(v, list) and (bool(v) or fspec.get("allow_empty", False)) and all(
            isinstance(x, str) and x for x in v
        )
    elif t == "table":
        ok = isinstance(v, dict)
    else:  # pragma: no cover - schema.toml is ours
        raise AssertionError(f"unknown schema type {t}")
    if ok and t in ("int", "float"):
        ok = _in_range(v, fspec)
    if not ok:
        rule = {"size": "[width, height] with 1..16384 each", "topics": "a topic or a list of topics",
                "table": "a table", "float": "a finite number"}.get(t, f"a {t}") + _range_rule(fspec)
        raise ConfigError(f"{where} = {v!r}: must be {rule}")
    choices = fspec.get("choices")
    if choices is not None and v not in choices:
        raise ConfigError(f"{where} = {v!r}: must be one of {', '.join(repr(c) for c in choices)}")
    mqtt = fspec.get("mqtt")
    if mqtt is not None:
        _check_topics(v, mqtt, fspec, where)
    if fspec.get("url") == "mqtt" and v != "":
        check_broker_url(v, where)
    if fspec.get("name"):
        _check_name(v, fspec["name"], where)
    return v


def _check_name(v: str, rule: str, where: str) -> None:
    """A camera name (it becomes the frames' source field) or an expression name, checked at load time."""
    from ferhal.protocol import Expression
    from ferhal.protocol.errors import FerhalError
    from ferhal.protocol.messages import check_source

    try:
        check_source(v) if rule == "source" else Expression.parse(v)
    except FerhalError as exc:
        reason = str(exc).split(": ", 1)[-1]
        raise ConfigError(f"{where} = {v!r}: {reason}") from None


def _in_range(v: float, fspec: dict[str, Any]) -> bool:
    if isinstance(v, float) and not math.isfinite(v):
        return False
    lo, hi, above = fspec.get("min"), fspec.get("max"), fspec.get("above")
    return (lo is None or v >= lo) and (hi is None or v <= hi) and (above is None or v > above)


def _range_rule(fspec: dict[str, Any]) -> str:
    parts = [f"{op} {fspec[k]:g}" for k, op in (("above", ">"), ("min", ">="), ("max", "<=")) if k in fspec]
    return (" " + " and ".join(parts)) if parts else ""


def _check_topics(v: Any, mqtt: str, fspec: dict[str, Any], where: str) -> None:
    """Topics are checked here, at load time: a bad one would otherwise fail in a running thread."""
    from ferhal.bus.topics import check_pattern, check_topic

    check = check_topic if mqtt == "topic" else check_pattern
    values = v if isinstance(v, list) else [v]
    for t in values:
        if t == "" and fspec.get("default") == "":
            continue  # unset: the tool's own default topic
        try:
            check(t)
        except ConfigError as exc:
            raise ConfigError(f"{where} = {v!r}: {exc}") from None


def _active(when: Any, variables: dict[str, str], label: str) -> bool:
    """``when = {var = "value"}`` (or a list of values): active when every variable matches."""
    if not when:
        return True
    for var, want in when.items():
        if var not in variables:
            raise ConfigError(f"{label}: when.{var}: no such variable in [vars]")
        allowed = [str(w) for w in (want if isinstance(want, list) else [want])]
        if variables[var] not in allowed:
            return False
    return True


# --------------------------------------------------------------------------- forward cycles

def topic_matches(pattern: str, topic: str) -> bool:
    """MQTT topic matching of ``topic`` against ``pattern`` with ``+`` and ``#``."""
    p, t = pattern.split("/"), topic.split("/")
    for i, part in enumerate(p):
        if part == "#":
            return True
        if i >= len(t):
            return False
        if part != "+" and part != t[i]:
            return False
    return len(p) == len(t)


def _check_forward_cycles(topo: Topology) -> None:
    forwards = topo.components("forward")
    for f in forwards:
        for t in f["to"]:
            if "+" in t or "#" in t:
                raise ConfigError(f"{topo.path}: {f.label}: to = {t!r}: a destination topic has no wildcards")
            _check_topics(t, "topic", {}, f"{topo.path}: {f.label}: to")

    def dest_broker(f: Component) -> str:
        return f.get("broker") or topo.broker

    edges: dict[int, list[int]] = {i: [] for i in range(len(forwards))}
    for i, f in enumerate(forwards):
        for j, g in enumerate(forwards):
            if dest_broker(f) == topo.broker and any(topic_matches(g["from"], t) for t in f["to"]):
                edges[i].append(j)
    state = [0] * len(forwards)  # 0 new, 1 on the stack, 2 done
    stack: list[int] = []

    def visit(i: int) -> None:
        state[i] = 1
        stack.append(i)
        for j in edges[i]:
            if state[j] == 1:
                loop = stack[stack.index(j):] + [j]
                route = " -> ".join(f"{forwards[k].label} ({forwards[k]['from']})" for k in loop)
                raise ConfigError(f"{topo.path}: forwards form a cycle: {route}")
            if state[j] == 0:
                visit(j)
        stack.pop()
        state[i] = 2

    for i in range(len(forwards)):
        if state[i] == 0:
            visit(i)
