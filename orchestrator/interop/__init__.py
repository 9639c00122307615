"""Our system in other FMI tools: SSP export (ssp), the foreign engines (foreign: ecos, fmpy's
simulate_ssp; libcosim), bound in runs.engines when this package is imported, and the whole
system as one FMU (container)."""
from . import (
    foreign,  # noqa: F401  (binds the foreign engines)
    libcosim,  # noqa: F401  (binds libcosim)
)
