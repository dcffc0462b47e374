"""What is in a dataset, as plain data (for `mirrorgen inspect` tables and --json)."""
from __future__ import annotations

import importlib.metadata
from pathlib import Path
from typing import Any

import numpy as np

from mirrorgen import dataset
from mirrorgen.errors import MirrorgenError


def installed_version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def inspect_dataset(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    problems: list[str] = []
    with dataset.open_dataset(path) as f:
        names = dataset.demo_names(f)
        if not names:
            raise MirrorgenError("no demo_<i> groups under data/", file=str(path))
        args = dataset.env_args(f, str(path))
        try:
            space = dataset.action_space(args, str(path)).name
        except MirrorgenError as exc:
            space = None
            problems.append(exc.message)
        lengths = np.array([dataset.num_samples(f, n, str(path)) for n in names])
        total = f["data"].attrs.get("total")
        if total is not None and int(total) != int(lengths.sum()):
            problems.append(f"data.attrs['total'] = {int(total)} but the demos hold {int(lengths.sum())} samples")
        from mirrorgen.roles import RoleRegistry

        registry = RoleRegistry()
        keys = []
        for k in dataset.describe_demo(f, names[0]):
            row = dict(k.__dict__)
            row["role"] = registry.role_of(k.path)
            if row["role"] is None:
                problems.append(f"{k.path}: no mirror rule (mirror needs --rule {k.path}=ROLE or --drop {k.path})")
            keys.append(row)
        masks = {k: int(len(v)) for k, v in f["mask"].items()} if "mask" in f else {}
        cameras = sorted({k["path"].split("/")[-1][: -len("_image")] for k in keys if k["path"].endswith("_image")})
        recorded = args.get("env_version")
        installed = installed_version("robosuite")
        if recorded and installed and recorded != installed:
            problems.append(f"recorded with robosuite {recorded}, installed {installed}")
        return {
            "file": str(path),
            "size_bytes": path.stat().st_size,
            "env_name": args.get("env_name"),
            "robosuite_recorded": recorded,
            "robosuite_installed": installed,
            "action_space": space,
            "demos": len(names),
            "samples": int(lengths.sum()),
            "length_min": int(lengths.min()),
            "length_mean": float(lengths.mean()),
            "length_max": int(lengths.max()),
            "cameras": cameras,
            "masks": masks,
            "keys": keys,
            "problems": problems,
        }
