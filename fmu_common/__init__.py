"""What every FMU of this project shares, written once: `checks` (plain value checks the
kernels use, no pythonfmu) and `shell` (the pythonfmu base class of the three FMU shells).

The build bundles this package into each FMU under a name unique to that FMU and build
(`fmu_common_k<hash>`), as it bundles the wings, and rewrites the wing's imports of it."""
