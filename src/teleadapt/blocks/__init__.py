"""Blocks of the paper's block diagram (fig. 5), one module each.

Each block is a packed parameter ``NamedTuple``, a preallocated state array and compiled
step functions that update the state in place (no allocation inside a tick).
"""
