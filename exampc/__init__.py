"""ExAMPC: the data-driven explainable and approximate NMPC.

The science core: Legendre splines and hulls, vehicle models, the NMPC,
scenarios and closed-loop simulation, learning and explanation. It knows
nothing of web, database or jobs; arrays in, arrays out.
"""

__version__ = "0.1.0"
API_PREFIX = "/api/v1"  # where the REST API of this version lives: served there, called there
