"""The tests' second factored domain, "beads on a wire": :class:`mtfactors.envs.BeadsOnAWire`.

Not the lake: 1 agent + 12 objects (F = 13), factor dimension D = 3, a
one-dimensional action table of 3 actions, dependency tuples of at most 2
factors (the factor and its nearest neighbour), two object types; every next
state is linear in ``z = (1, x_h, a)``. It used to live here and is now public
(its equations, constants and task are in its docstring and in
``docs/own-domain.md``); the tests import it from here as before.
"""

from mtfactors.envs.beads import BeadsOnAWire

__all__ = ["BeadsOnAWire"]
