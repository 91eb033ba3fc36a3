"""``uavflow flow ...``: generate, inspect and render flow records."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from uavflow.cli._app import app, console, print_json
from uavflow.flow.dataset import open_flow

flow_app = typer.Typer(
    help="Generate, inspect and render flow records (netCDF, the DESIGN.md contract).",
    no_args_is_help=True,
)
app.add_typer(flow_app, name="flow")


@flow_app.command("info")
def info(
    file: Path = typer.Argument(..., help="A flow file (netCDF)."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Validate a flow file and print its grid, time span, v_max, obstacles and provenance."""
    flow = open_flow(file)
    facts = flow.summary()
    if json_out:
        print_json(facts)
        return
    g, t = facts["grid"], facts["time"]
    table = Table(title=f"{file}", show_header=False, title_justify="left")
    table.add_column(style="bold cyan")
    table.add_column()
    table.add_row("title", str(facts["title"]))
    table.add_row("source", str(facts["source"]))
    table.add_row("grid", f"{g['nx']} x {g['ny']}  (dx={g['dx']:.4g}, dy={g['dy']:.4g} h)")
    table.add_row("domain", f"x in [{g['x'][0]:.4g}, {g['x'][1]:.4g}], "
                            f"y in [{g['y'][0]:.4g}, {g['y'][1]:.4g}] h")
    table.add_row("time", f"{t['frames']} frames, t in [{t['start']:.4g}, {t['end']:.4g}], "
                          f"dt={t['dt']:.4g} h/U_inf")
    table.add_row("v_max", f"{facts['v_max']:.4g} U_inf")
    if facts["reynolds_number"] is not None:
        table.add_row("Re", f"{facts['reynolds_number']:.4g}")
    periodic = [a for a, p in facts["periodic"].items() if p]
    table.add_row("periodic", ", ".join(periodic) if periodic else "no")
    for k, o in enumerate(facts["obstacles"]):
        table.add_row(f"obstacle {k}", f"x in [{o['xmin']:.4g}, {o['xmax']:.4g}], "
                                       f"y in [{o['ymin']:.4g}, {o['ymax']:.4g}]")
    for k, c in enumerate(facts["circles"]):
        table.add_row(f"circle {k}", f"centre ({c['xc']:.4g}, {c['yc']:.4g}), r={c['r']:.4g}")
    table.add_row("solid fraction", f"{facts['solid_fraction']:.3%}")
    prov = facts["provenance"]
    if isinstance(prov, dict):
        table.add_row("created by", f"uavflow {prov.get('tool_version')} at {prov.get('created')}")
        table.add_row("command", str(prov.get("command")))
        for inp in prov.get("inputs", []):
            table.add_row("input", f"{inp['path']}  sha256 {inp['sha256'][:16]}...")
    console.print(table)


@flow_app.command("show")
def show(
    file: Path = typer.Argument(..., help="A flow file (netCDF)."),
    out: Path = typer.Option(None, "--out", "-o",
                             help="Output PNG (or .gif/.mp4 with --animate). "
                                  "Default: FILE with the suffix replaced."),
    frame: int = typer.Option(0, "--frame", "-f", help="Snapshot index to render (PNG)."),
    component: str = typer.Option("u", "--component", "-c",
                                  help="u (streamwise, the paper's Figure 1), v, speed or "
                                       "vorticity."),
    animate: bool = typer.Option(False, "--animate", help="Render an animation over time."),
    start: int = typer.Option(0, "--start", help="First frame of the animation."),
    stop: int = typer.Option(None, "--stop", help="End frame (exclusive) of the animation."),
    every: int = typer.Option(1, "--every", min=1, help="Animate every n-th frame."),
    fps: int = typer.Option(12, "--fps", min=1, help="Animation frames per second."),
) -> None:
    """Render a snapshot of a flow file as a PNG (buildings outlined in red), or an animation."""
    from uavflow.plots.flow import render_flow_animation, render_flow_png

    flow = open_flow(file)
    if animate:
        target = out if out is not None else file.with_suffix(".gif")
        stop_ = flow.nt if stop is None else min(stop, flow.nt)
        render_flow_animation(flow, target, range(start, stop_, every), component, fps)
    else:
        if frame < 0:
            frame += flow.nt
        target = out if out is not None else file.with_suffix(".png")
        render_flow_png(flow, target, frame, component)
    console.print(f"wrote {target}")
