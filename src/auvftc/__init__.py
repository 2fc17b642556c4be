"""auvftc: fault-tolerant model predictive control of an autonomous underwater vehicle.

The library is a pure core (dynamics, Jacobians, QP construction, metrics) with thin
shells: estimators and controllers with a step API, and FMI 2.0 co-simulation units
in ``fmus/`` that map FMI variables onto these objects. ``docs/spec.md`` is the
specification every module cites ("SPEC §n" is its section n).
"""

__version__ = "0.1.0"
