"""``spm-scan datasets list|show``: the bundled images."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.cli.options import Subparsers, positive


def _cmd_datasets_list(a: argparse.Namespace) -> int:
    from spm_scan.sample.registry import list_datasets

    entries = list_datasets()
    if a.json:
        print(
            json.dumps(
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
        print(json.dumps(d, default=str))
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
    try:
        fig.savefig(path)
    except OSError as exc:
        raise ConfigError(f"--preview: cannot write {path} ({exc.strerror or exc})") from None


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
    q.add_argument("--preview", metavar="FILE.png", help="write a picture of the image")
    q.set_defaults(func=_cmd_datasets_show)
