"""Where data comes from: sensors, geodesy, orbit simulation, simulated campaigns."""
