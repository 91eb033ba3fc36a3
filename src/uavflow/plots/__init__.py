"""Figures: flow snapshots and animations, evaluation trajectories, training curves."""

from uavflow.plots.flow import draw_flow, render_flow_animation, render_flow_png
from uavflow.plots.training import (
    read_metrics,
    render_compare,
    render_learning_curve,
    render_mu_sigma,
)
from uavflow.plots.trajectories import (
    render_episode_animation,
    render_trajectories,
    render_trajectory_panels,
)

__all__ = [
    "draw_flow",
    "read_metrics",
    "render_compare",
    "render_episode_animation",
    "render_flow_animation",
    "render_flow_png",
    "render_learning_curve",
    "render_mu_sigma",
    "render_trajectories",
    "render_trajectory_panels",
]
