"""``spm-scan datasets list|show``: the bundled images."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.base.files import Output, atomic_path
from spm_scan.base.serial import json_text
from spm_scan.cli.options import Subparsers, declare_paths, positive

PREVIEW_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg", "tif", "tiff", "webp", "eps", "ps")
"""What ``--preview`` writes (by the file's suffix; matplotlib's formats)."""


def _cmd_datasets_list(a: argparse.Namespace) -> int:
    from spm_scan.sample.registry import list_datasets

    entries = list_datasets()
    if a.json:
        print(
            json_text(
                [
                    {
                        "name": e.name,
                        "file": e.file,
                        "channel": e.channel,
                        "pixel_size_nm": e.pixel_size_nm,
                        "features": list(e.features),
                        "licence": e.licence,
                        "description": e.description,
                    }
                    for e in entries
                ]
            )
        )
        return 0
    print(f"{'name':<20} {'features':<16} {'licence':<13} {'file':<45} description")
    for e in entries:
        print(
            f"{e.name:<20} {','.join(e.features):<16} {e.licence:<13} {e.file:<45} {e.description}"
        )
    return 0


def _preview_output(a: argparse.Namespace) -> list[Output]:
    """``--preview FILE``: a picture format matplotlib writes, known by its suffix (checked
    before the image is read)."""
    if a.preview is None:
        return []
    fmt = Path(a.preview).suffix.lower().removeprefix(".")
    if fmt not in PREVIEW_FORMATS:
        raise ConfigError(
            f"--preview {a.preview}: expected a picture file name ending in "
            + ", ".join("." + f for f in PREVIEW_FORMATS)
        )
    return [Output(a.preview, "--preview", replace=True)]


def _cmd_datasets_show(a: argparse.Namespace) -> int:
    from spm_scan.sample.levelling import Preprocessing
    from spm_scan.sample.registry import describe
    from spm_scan.sample.spec import SampleSpec, load_sample

    topo, _ = load_sample(
        SampleSpec(
            path=a.sample,
            pixel_size_nm=a.pixel_size_nm,
            channel=a.channel,
            preprocessing=Preprocessing(),
        )
    )
    d = describe(topo)
    if a.preview:
        _preview(topo, a.preview)
        d["preview"] = a.preview
    if a.json:
        print(json_text(d))
        return 0
    for k, v in d.items():
        print(f"{k:<18} {v}")
    return 0


def _preview(topo: Any, path: str) -> None:
    from spm_scan.reports.plots import sample_figure

    fig = sample_figure(
        topo,
        title=f"{Path(str(topo.metadata.get('source', ''))).name} [{topo.metadata.get('channel', '')}]",
    )
    fmt = Path(path).suffix.lower().removeprefix(".")
    with atomic_path(path, what="the preview", error=ConfigError) as tmp:
        fig.savefig(tmp, format=fmt)


def add_datasets(sub: Subparsers) -> None:
    """Register ``spm-scan datasets`` on ``sub``."""
    p = sub.add_parser(
        "datasets",
        help="bundled datasets: list them, show one",
        description="The bundled real SPM images (with licences and provenance).",
    )
    dsub = p.add_subparsers(dest="datasets_command", metavar="ACTION")
    dsub.required = True
    q = dsub.add_parser("list", help="list the bundled datasets")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_cmd_datasets_list)
    q = dsub.add_parser(
        "show", help="shape, pixel size, height range, channel, orientation of an image"
    )
    q.add_argument("sample", metavar="NAME|PATH", help="a registry name or a file")
    q.add_argument("--channel")
    q.add_argument("--pixel-size-nm", type=positive)
    q.add_argument(
        "--json",
        action="store_true",
        help="one object with shape, pixel_size_nm, z_min_nm, z_max_nm, channel, ...",
    )
    q.add_argument(
        "--preview",
        metavar="FILE.png",
        help="write a picture of the image (.png, .pdf, .svg, ...; replaced if it exists)",
    )
    declare_paths(q, inputs=("sample",), more=_preview_output)
    q.set_defaults(func=_cmd_datasets_show)
