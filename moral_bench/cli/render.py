"""`moral-bench render --dataroot D --version V --sample TOKEN --out F.png` (SPEC section 13)."""

from __future__ import annotations

from pathlib import Path

import click

from moral_bench.cli.options import out_option


@click.command(name="render")
@click.option("--dataroot", required=True, type=click.Path(file_okay=False), help="nuScenes-format dataroot.")
@click.option("--version", "version", required=True, help="Version folder, e.g. v1.0-mini or v1.0-synth.")
@click.option("--sample", required=True, help="Sample token of the keyframe to render.")
@out_option("Output PNG path.")
def command(dataroot: str, version: str, sample: str, out: Path) -> None:
    """Render one keyframe's BEV image (renderer v1) to a PNG."""
    from moral_bench.builders.extract import open_source
    from moral_bench.render import drawn_wedges, encode_png, render_bev
    from moral_bench.spec import RENDERER_V1 as R

    frame = open_source(dataroot, version).frame(sample)  # DatasetError (exit 2) naming an unknown token
    wedges = drawn_wedges(frame)
    png = encode_png(render_bev(frame, wedges))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(png)
    click.echo(
        f"wrote {out} ({R.size_px} x {R.size_px} BEV, renderer v{R.version}, {len(wedges)} radar wedges)"
    )
