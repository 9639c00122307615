"""Viscoplastic terrain (paper eqs. 4-10): pure kernels and, in terrain_slave.py, its FMU shell."""
