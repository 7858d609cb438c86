"""Closed-loop scenarios: data that says what a run faces (path, references, obstacles).

- `exampc.scenarios.avp`: automated valet parking (randomized parking-lot paths,
  static obstacles and crossing pedestrians, three tunings).
"""
