"""Analysis of simulation results: the papers' claims, and the reproduction of their figures."""
