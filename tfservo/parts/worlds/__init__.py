"""Worlds (backends) behind one small interface: see ``base.World``."""
