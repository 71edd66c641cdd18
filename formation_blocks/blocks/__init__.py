"""The thesis's boxes, one module each, written on the block framework of ``core``.

``vehicle`` (quadrotor model, limits), ``control`` (cascaded PD), ``params``
(Table 5.2), ``trajectory`` and ``shapes`` (the virtual leader's path and the
formation), ``graph`` (communication graph), ``consensus`` (4.4)-(4.8),
``reference`` (the reference controller and its QP), ``governors`` (the other
reference controllers) and ``disturbances`` (blocks added to a vehicle).
"""
