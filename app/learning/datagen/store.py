"""A dataset folder on disk: `manifest.json` and `shards/shard-NNNNN.npz` (keys: SHARD_KEYS).

Shards are written atomically (a temporary file, then a rename) and byte for byte reproducible (the
npz's zip entries carry a fixed date), so the same shard made on two machines has the same sha256.
The manifest is rewritten, also atomically, after every shard: whatever stopped a run, every shard it
lists is complete, and a rerun continues from there.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np

from app.core.errors import UserError
from app.core.files import file_sha256  # noqa: F401 - the store's checksums
from app.core.provenance import provenance, software_version

MANIFEST = "manifest.json"
SHARDS = "shards"
SPLIT_NAMES = ("train", "validation", "test")
SHARD_KEYS = ("depth", "labels", "reach", "box_before", "box_after", "box_before_true", "box_after_true",
              "grasp_base", "pull_base", "grasp_pixel", "grasped", "split", "instance_id", "srpm_window_m",
              "map_size")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def shard_name(index: int) -> str:
    return f"{SHARDS}/shard-{index:05d}.npz"


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_shard(folder: Path, index: int, arrays: dict[str, np.ndarray]) -> tuple[str, str]:
    """Write one shard; (file name relative to the folder, sha256)."""
    name = shard_name(index)
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(f) -> None:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for key in SHARD_KEYS:
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                with zf.open(info, "w", force_zip64=True) as entry:
                    np.lib.format.write_array(entry, np.asanyarray(arrays[key]), allow_pickle=False)

    _atomic_write(path, write)
    return name, file_sha256(path)


def write_shard_file(folder: Path, entry: dict, data: bytes) -> None:
    """Write a shard made elsewhere (a cluster's worker) as its manifest entry names it, after checking
    its bytes against the entry's sha256."""
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise UserError(f"shard {entry['index']}: the bytes that arrived do not match the worker's sha256")
    path = folder / entry["file"]
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, lambda f: f.write(data))


def read_shard_arrays(path: Path, keys: tuple[str, ...] = SHARD_KEYS) -> dict[str, np.ndarray]:
    """Arrays of a shard; UserError naming the file when it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing:
                raise UserError(f"{path}: not a datagen shard, missing {', '.join(missing)}")
            return {k: npz[k] for k in keys}
    except UserError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: corrupt or truncated shard ({type(exc).__name__}: {exc})") from None


def write_manifest(folder: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=1, sort_keys=False).encode()
    _atomic_write(folder / MANIFEST, lambda f: f.write(text))


def read_manifest(folder: Path) -> dict | None:
    """The folder's manifest, None if it has none; UserError naming it when it is malformed."""
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None
    keys = manifest if isinstance(manifest, dict) else {}
    missing = [k for k in ("format", "config_hash", "config", "shards") if k not in keys]
    if missing:
        raise UserError(f"{path}: not a datagen manifest, missing {', '.join(missing)}")
    return manifest


def new_manifest(config, instances_planned: int) -> dict:
    described = config.describe()
    return {
        "format": described["format"],
        "software_version": software_version(),
        "provenance": provenance(),
        "config_hash": config.hash(),
        "map_size": config.map_config.size,
        "srpm_window_m": config.map_config.srpm_window_m,
        "instances_planned": instances_planned,
        "config": described,
        "shards": [],
        "counts": dict.fromkeys(SPLIT_NAMES, 0),
        "stats": {},
    }


def add_shard(manifest: dict, entry: dict, counts: dict, stats: dict) -> None:
    """Record a finished shard (replacing an older entry of the same index) and recount the splits."""
    manifest["shards"] = sorted([e for e in manifest["shards"] if e["index"] != entry["index"]] + [entry],
                                key=lambda e: e["index"])
    manifest.setdefault("shard_counts", {})[str(entry["index"])] = counts
    manifest["stats"][str(entry["index"])] = stats
    total = dict.fromkeys(SPLIT_NAMES, 0)
    for per_shard in manifest["shard_counts"].values():
        for name in SPLIT_NAMES:
            total[name] += per_shard[name]
    manifest["counts"] = total


def verified_shard(folder: Path, entry: dict) -> Path:
    """The path of a manifest's shard, checked against its sha256; UserError naming it otherwise."""
    path = folder / entry["file"]
    if not path.is_file():
        raise UserError(f"{path}: listed in {folder / MANIFEST} but missing")
    if file_sha256(path) != entry["sha256"]:
        raise UserError(f"{path}: sha256 does not match {folder / MANIFEST} (corrupt or truncated)")
    return path


def merge(sources: list[Path], out: Path) -> dict:
    """Merge shard sets (e.g. from a cluster's job array) into `out`; the merged manifest.

    The sets must share the config hash; a shard index found twice must be the same file (same
    sha256), as a deterministic shard made twice is. Every shard is checked before anything is written.
    """
    if not sources:
        raise UserError("merge needs at least one dataset folder")
    manifests = []
    for folder in sources:
        manifest = read_manifest(folder)
        if manifest is None:
            raise UserError(f"{folder / MANIFEST}: missing; is {folder} a `deri datagen` output folder?")
        manifests.append(manifest)
    first, base = sources[0], manifests[0]
    for folder, manifest in zip(sources[1:], manifests[1:]):
        if manifest["config_hash"] != base["config_hash"]:
            raise UserError(f"{folder / MANIFEST}: config hash {manifest['config_hash']} differs from "
                            f"{first / MANIFEST} ({base['config_hash']}): these shards belong to different datasets")
    merged = {**base, "shards": [], "shard_counts": {}, "stats": {}, "counts": dict.fromkeys(SPLIT_NAMES, 0),
              "instances_planned": max(m["instances_planned"] for m in manifests),
              "software_version": ", ".join(sorted({m["software_version"] for m in manifests}))}
    chosen: dict[int, tuple[Path, dict, dict]] = {}
    for folder, manifest in zip(sources, manifests):
        for entry in manifest["shards"]:
            path = verified_shard(folder, entry)
            index = entry["index"]
            if index in chosen and chosen[index][1]["sha256"] != entry["sha256"]:
                raise UserError(f"{path}: shard {index} is also in {chosen[index][0]} with different contents")
            chosen[index] = (path, entry, manifest)
    out.mkdir(parents=True, exist_ok=True)
    (out / SHARDS).mkdir(exist_ok=True)
    for index, (path, entry, manifest) in sorted(chosen.items()):
        target = out / entry["file"]
        if path.resolve() != target.resolve():
            tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
            shutil.copyfile(path, tmp)
            os.replace(tmp, target)
        add_shard(merged, entry, manifest["shard_counts"][str(index)], manifest["stats"].get(str(index), {}))
    write_manifest(out, merged)
    return merged
