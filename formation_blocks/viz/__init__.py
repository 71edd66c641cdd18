"""Figures, block diagrams and animation: ``style``, ``diagram_view``, ``animation``."""
