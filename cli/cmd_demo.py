"""`gsmap demo`."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap_cli.common import verbosity


@click.command("demo")
@click.option("-o", "--out", type=click.Path(path_type=Path), default=Path("demo_out"), help="Output folder.")
@click.option("--preset", default="town", type=click.Choice(["town", "boulevard", "highway"]))
@click.option("--frames", type=int, default=24, help="Frames of the synthetic drive.")
@click.option("--scale", type=float, default=0.5, help="Image scale (1 = KITTI's 1242x375).")
@click.option("--iters", type=int, default=600, help="Build iterations.")
@click.option("--queries", type=int, default=None, help="Evaluate only the first N queries.")
@verbosity
def demo(out, preset, frames, scale, iters, queries):
    """synth -> build -> bake-anchors -> eval on small defaults; prints the accuracy and timing table."""
    from gsmap.config import write_resolved
    from gsmap.demo import DemoConfig, run_demo
    from gsmap.reloc.evaluate import format_table

    cfg = DemoConfig(preset=preset, frames=frames, scale=scale, build_iters=iters, queries=queries)
    out.mkdir(parents=True, exist_ok=True)
    write_resolved(cfg, out, name="demo_config.json")
    res = run_demo(out, cfg, on_stage=lambda name, text: click.echo(text + "\n"))
    click.echo(format_table(res["metrics"]))
    click.echo("stage seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in res["seconds"].items()))
    click.echo(f"outputs: {out}")


COMMANDS = [demo]
