"""Viewing runs in Foxglove: the layout shipped for the bags (``foxglove_layout.json``) and what made it."""
