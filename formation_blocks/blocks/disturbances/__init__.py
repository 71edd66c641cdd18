"""Disturbances of the vehicles: one module per kind (``wind``)."""
