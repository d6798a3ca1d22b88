"""Topologies: one TOML file describes a whole deployment; ``ferhal run FILE --node NAME`` starts one part.

See :mod:`ferhal.topology.model` for the file format, :mod:`ferhal.topology.mirror` for mirrored
methods, and :mod:`ferhal.topology.forward` for topic-to-topic forwards.
"""

from .model import Component, Node, Topology, load_topology, parse_topology

__all__ = ["Component", "Node", "Topology", "load_topology", "parse_topology"]
