"""PD-tracked mixture of the Dirichlet and Neumann harmonic controllers; learns the mixing coefficient online."""
