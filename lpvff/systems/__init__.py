"""The paper's example: the two-mass plant, the controller, fourth-order trajectories and the closed-loop simulator.

Modules: controller, plant, simulation, trajectory.
"""
