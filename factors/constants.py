"""Physical constants, GRS80 / ITRF97 (the PRISM paper (Rodrigues, Mitishita & Ferreira,
"Orientação de imagens PRISM-ALOS utilizando diferentes modelos de plataforma"), after Eq. 22).
SI units.

Every module takes its constants from here; none are repeated elsewhere.
"""

GM = 3.986005e14          # geocentric gravitational constant [m^3 s^-2]
A_E = 6378137.0           # equatorial radius (GRS80 semi-major axis) [m]
OMEGA_E = 7.292115e-5     # Earth rotation rate [rad s^-1]
J2 = 1.08263e-3           # second zonal harmonic (unnormalised) [-]
F_GRS80 = 1.0 / 298.257222101  # GRS80 flattening [-]

# Beyond GRS80 (used where a model needs them)
J3 = -2.53265648533e-6    # EGM96 unnormalised zonal harmonics (J_n = -C_n0), optional orbit-arc terms
J4 = -1.61962159137e-6
C_LIGHT = 299792458.0     # speed of light [m/s] (velocity aberration)
REFRACTIVITY = 2.76e-4    # n - 1 of dry air at 101325 Pa, 15 C, ~0.65 um (panchromatic)
COLUMN_HEIGHT = 8434.5    # p0 / (g rho0) of the standard atmosphere [m]: the integral of (n - 1)
                          # over height is REFRACTIVITY * COLUMN_HEIGHT * p(h) / p0
