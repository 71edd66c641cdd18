"""The block framework: CasADi-backed python-control systems and how they compose.

Nothing here knows about quadrotors. ``block`` is the public block-writing API
(:func:`~formation_blocks.casadi_nlsys`, :func:`~formation_blocks.make_function`),
``tracing`` turns a plain Python update function into CasADi, ``compose`` flattens
an interconnection into one model, ``diagram`` is the Simulink-like diagram object,
``linearization`` the loop analysis, ``params`` the resolution and checking of
python-control parameters, and ``ctcompat`` every use of python-control's private
attributes. Layers above import from here; this package imports none of them.
"""
