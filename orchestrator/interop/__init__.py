"""Our system in other FMI tools: SSP export (ssp) and the foreign engines (foreign), bound in
runs.engines when this package is imported."""
from . import foreign  # noqa: F401  (binds the foreign engines)
