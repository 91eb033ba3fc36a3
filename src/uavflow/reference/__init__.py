"""Optimal references for the urban task: bounds on the arrival time of each episode.

- :mod:`uavflow.reference.level_set`: the lower bound, the reachable front of a vehicle
  with the env's speed cap (no acceleration or turn limits), by a level-set equation;
- :mod:`uavflow.reference.trajopt`: the upper bound, the env's own dynamics optimised
  with torch autograd and replayed through the real env.
"""
