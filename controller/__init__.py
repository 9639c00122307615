"""Hopping controllers (paper Sections II and IV): pure kernels and, in controller_slave.py, the FMU shell."""
