"""Occupancy maps, harmonic potentials (Laplace with Dirichlet and Neumann boundaries) and the field node."""
