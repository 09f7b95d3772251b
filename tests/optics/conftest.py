"""Shared tolerances for the optics tests (mm unless named otherwise)."""

#: finite-difference checks of sag derivatives
FD_RTOL = 1e-6
#: the numpy tracer vs the optiland oracle: EFL/BFL (mm) and RMS spot (relative)
ORACLE_EFL_TOL_MM = 1e-6
ORACLE_RMS_RTOL = 1e-3
