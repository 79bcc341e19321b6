"""Physical constants, GRS80 / ITRF97 (seed 1, after Eq. 22). SI units.

Every module takes its constants from here; none are repeated elsewhere.
"""

GM = 3.986005e14          # geocentric gravitational constant [m^3 s^-2]
A_E = 6378137.0           # equatorial radius (GRS80 semi-major axis) [m]
OMEGA_E = 7.292115e-5     # Earth rotation rate [rad s^-1]
J2 = 1.08263e-3           # second zonal harmonic (unnormalised) [-]
F_GRS80 = 1.0 / 298.257222101  # GRS80 flattening [-]
