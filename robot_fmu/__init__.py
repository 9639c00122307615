"""Two-mass hopping robot (paper eqs. 11-15): pure kernels and, in robot_slave.py, its FMU shell."""
