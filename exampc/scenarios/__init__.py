"""Closed-loop scenarios: data that says what a run faces (path, references, obstacles).

- `exampc.scenarios.avp`: automated valet parking (randomized parking-lot paths,
  static obstacles and crossing pedestrians, three tunings).
"""

# SQP with DAQP, failed steps rescued by IPOPT: in bench/bench_nmpc_avp.py the fastest
# configuration that gives an accepted plan on as many steps as IPOPT alone.
DEFAULT_SOLVER = "sqp-daqp"
SCENARIOS = ("avp", "racing")  # the modules here that run campaigns
CAMPAIGN_SIZE = 8  # scenarios of a campaign when none is given: CLI, API and job alike
