"""`gsmap bake-anchors`."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap.anchors.config import PRESETS, AnchorConfig
from gsmap_cli.common import verbosity

_D = AnchorConfig()


def _floats(text: str | None, what: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip() != "")
    except ValueError:
        raise click.BadParameter(f"{what} must be comma-separated numbers, got '{text}'") from None
    if not vals or any(v != v or abs(v) == float("inf") for v in vals):
        raise click.BadParameter(f"{what} needs finite numbers, got '{text}'")
    return vals


def _csv(v: tuple[float, ...]) -> str:
    return ",".join(f"{x:g}" for x in v)


@click.command("bake-anchors")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.option("--preset", default="default", type=click.Choice(sorted(PRESETS)),
              help="Named settings; the options below override them.")
@click.option("--spacing", type=float, default=None, help=f"Metres of path between keyframes [{_D.spacing:g}].")
@click.option("--max-yaw", type=float, default=None,
              help=f"Degrees of heading change that force a keyframe [{_D.max_yaw:g}].")
@click.option("--lateral", default=None, help=f"Lateral offsets in metres along the camera x axis [{_csv(_D.lateral)}].")
@click.option("--yaw", default=None, help=f"Heading offsets in degrees [{_csv(_D.yaw)}].")
@click.option("--features", default=None,
              help=f"Feature pipelines, comma-separated; the first also builds the default index [{','.join(_D.features)}].")
@click.option("--max-keypoints", type=int, default=None, help=f"Keypoints per anchor at most [{_D.max_keypoints}].")
@click.option("--descriptor", type=click.Choice(["vlad"]), default=None, help="Global descriptor [vlad].")
@click.option("--vlad-k", type=int, default=None, help=f"VLAD codebook size [{_D.vlad_k}].")
@click.option("--pca-dim", type=int, default=None, help=f"PCA-whiten VLAD to this many dims, 0 = off [{_D.pca_dim}].")
@click.option("--index", "index_kind", type=click.Choice(["auto", "flat", "ivf", "hnsw"]), default=None,
              help="faiss index: auto = exhaustive up to 10k anchors, IVF above [auto].")
@click.option("--backend", type=click.Choice(["auto", "cpu", "cuda"]), default=None, help="Renderer backend [auto].")
@click.option("--with-dynamic", is_flag=True, default=False,
              help="Also render the dynamic nodes at each anchor's source frame (default: static scene only).")
@click.option("--overwrite", is_flag=True, default=False, help="Re-bake everything instead of completing what exists.")
@verbosity
def bake_anchors_cmd(map_dir, preset, spacing, max_yaw, lateral, yaw, features, max_keypoints, descriptor, vlad_k,
                     pca_dim, index_kind, backend, with_dynamic, overwrite):
    """Render sparse RGB-D anchors of MAP, extract and cache their local features and
    build the global index (MAP/anchors/). Re-running completes an interrupted bake and
    adds new extractors without redoing the rest."""
    from gsmap.anchors.bake import bake_anchors
    from gsmap.anchors.store import AnchorLibrary
    from gsmap.config import resolve

    feats = tuple(f.strip() for f in features.split(",") if f.strip()) if features is not None else None
    if feats is not None and not feats:
        raise click.BadParameter("--features needs at least one pipeline")
    cfg = resolve(PRESETS, preset, spacing=spacing, max_yaw=max_yaw, lateral=_floats(lateral, "--lateral"),
                  yaw=_floats(yaw, "--yaw"), features=feats, max_keypoints=max_keypoints, descriptor=descriptor,
                  vlad_k=vlad_k, pca_dim=pca_dim, index=index_kind, backend=backend,
                  with_dynamic=with_dynamic or None, overwrite=overwrite or None)
    path = bake_anchors(map_dir, cfg)
    lib = AnchorLibrary.load(map_dir)
    ix = lib.manifest["index"][lib.default_descriptor]
    click.echo(f"{len(lib)} anchors, features: {', '.join(lib.extractors)}, index {lib.default_descriptor} "
               f"({ix['kind']}, {ix['dim']}-d) -> {path}")


COMMANDS = [bake_anchors_cmd]
