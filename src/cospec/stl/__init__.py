"""Parametric Signal Temporal Logic in discrete time, evaluated in batches with numpy.

>>> f = parse("G(not((x < a) or (x > b)))", signals=["x"])
>>> f.parameters
('a', 'b')
>>> str(f.bind(a=-1.2, b=1.0))
'G(not((x < -1.2) or (x > 1.0)))'

Semantics: predicate ``e > c`` has robustness ``e - c`` and ``e < c`` has ``c - e`` (the same
for ``>=``/``<=``); ``not`` negates; ``and``/``or`` are min/max; ``G``/``F`` are min/max over the
window ``[t+a, t+b]`` (unbounded: to the end), truncated at the end of the trace, with an empty
window giving ``+inf``/``-inf``; ``true``/``false`` are ``+inf``/``-inf``. ``U`` is the strict
until of rtamt: the left side must hold on ``[t, t')``, not on ``[t, t']`` as the paper's table
writes it. Results at time 0 equal rtamt's discrete-time offline robustness.
"""

from cospec.stl.formula import Formula, cost, parse, pointwise, robustness, satisfied
from cospec.stl.parser import STLSyntaxError

__all__ = [
    "Formula",
    "STLSyntaxError",
    "cost",
    "parse",
    "pointwise",
    "robustness",
    "satisfied",
]
