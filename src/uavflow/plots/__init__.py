"""Figures: flow snapshots and animations (more join as the pipeline grows)."""

from uavflow.plots.flow import draw_flow, render_flow_animation, render_flow_png

__all__ = ["draw_flow", "render_flow_animation", "render_flow_png"]
