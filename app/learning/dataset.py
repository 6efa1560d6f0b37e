"""Reading a `deri datagen` dataset folder (manifest.json + shards/shard-NNNNN.npz) for training.

Every shard is checked against the manifest (sha256) and for its keys and map size before use, so a
bad file ends in one line naming it. Only the arrays the networks need are kept, in their stored
compact types (float16 depth, uint8 maps: about 16 kB an instance at w = 64, 320 MB for the paper's
20,000); inputs and labels are built per batch by app/policy/nets/encoding.py.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from app.core.files import file_sha256
from app.core.errors import UserError
from app.perception.maps import MapConfig
from app.policy.nets.encoding import training_pair

MANIFEST_FORMAT = 1
SPLITS = ("train", "validation", "test")
MAP_KEYS = ("depth", "labels", "reach")
VECTOR_KEYS = {"box_before": 3, "box_after": 3, "pull_base": 3, "grasp_pixel": 2}
FLAG_KEYS = ("grasped", "split")
SCALAR_KEYS = ("map_size", "srpm_window_m")
SHARD_KEYS = MAP_KEYS + tuple(VECTOR_KEYS) + FLAG_KEYS + SCALAR_KEYS
KEPT_KEYS = MAP_KEYS + tuple(VECTOR_KEYS)


@dataclass(frozen=True)
class DatasetInfo:
    folder: Path
    manifest_sha256: str
    software_version: str
    map_config: MapConfig
    keeps_other_rope: bool = False  # s shows a second agent's rope where there is one (deri datagen --keep-other-rope)
    primitive: str = "igp"  # "held": DeRi-Bot's pulls of a rope end held from the start; no grasps for GPN


class SplitData(torch.utils.data.Dataset):
    """One split's instances. Items are indices; `batch` gathers the arrays of many at once, so a
    DataLoader with `BatchCollate` encodes whole batches in numpy instead of one instance at a time."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        self.arrays = arrays

    def __len__(self) -> int:
        return len(self.arrays["depth"])

    def __getitem__(self, index: int) -> int:
        return index

    def batch(self, indices: list[int]) -> dict[str, np.ndarray]:
        idx = np.asarray(indices)
        return {key: value[idx] for key, value in self.arrays.items()}


class BatchCollate:
    """(inputs, targets) of one net for a list of indices; a class so DataLoader workers can pickle it."""

    def __init__(self, split: SplitData, net: str, map_config: MapConfig):
        self.split, self.net, self.map_config = split, net, map_config

    def __call__(self, indices: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        return training_pair(self.net, self.split.batch(indices), self.map_config)


def read_manifest(folder: Path, map_size: int, preset_name: str) -> tuple[dict, str]:
    path = folder / "manifest.json"
    if not folder.is_dir():
        raise UserError(f"{folder}: no such dataset folder; make one with `deri datagen --out {folder} --instances N`")
    if not path.is_file():
        raise UserError(f"{path}: missing; is {folder} a dataset from `deri datagen --out {folder}`?")
    raw = path.read_bytes()
    try:
        manifest = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{path}: expected a JSON object")
    missing = [k for k in ("format", "map_size", "srpm_window_m", "shards") if k not in manifest]
    if missing:
        raise UserError(f"{path}: missing keys {', '.join(missing)}")
    if manifest["format"] != MANIFEST_FORMAT:
        raise UserError(f"{path}: dataset format {manifest['format']!r}, this version reads format {MANIFEST_FORMAT}")
    if manifest["map_size"] != map_size:
        raise UserError(f"{path}: map size {manifest['map_size']} does not match preset {preset_name} "
                        f"(map size {map_size}); generate the data at {map_size} or pick the matching preset")
    if not manifest["shards"]:
        raise UserError(f"{path}: lists no shards; run `deri datagen --out {folder}` to make some")
    return manifest, hashlib.sha256(raw).hexdigest()


def _shard_path(folder: Path, entry: dict, manifest_path: Path) -> Path:
    name = entry.get("file") if isinstance(entry, dict) else None
    if not isinstance(name, str):
        raise UserError(f"{manifest_path}: a shard entry has no file name: {entry!r}")
    for candidate in (folder / name, folder / "shards" / name):
        if candidate.is_file():
            return candidate
    raise UserError(f"{folder / 'shards' / Path(name).name}: listed in {manifest_path} but missing")


def read_shard(path: Path, expected_sha256: str | None, map_size: int, srpm_window_m: float) -> dict[str, np.ndarray]:
    """The kept arrays of a shard's grasped instances, plus `split`; UserError naming the file if bad."""
    if expected_sha256 and file_sha256(path) != expected_sha256:
        raise UserError(f"{path}: sha256 does not match the manifest (corrupt or truncated); "
                        f"delete it and rerun `deri datagen` on the folder to regenerate it")
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in SHARD_KEYS if k not in npz.files]
            if missing:
                raise UserError(f"{path}: missing keys {', '.join(missing)}")
            data = {k: npz[k] for k in SHARD_KEYS}
    except UserError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: cannot be read as an npz shard ({type(exc).__name__}: {exc}); "
                        f"delete it and rerun `deri datagen` on the folder") from None
    if int(data["map_size"]) != map_size:
        raise UserError(f"{path}: map size {int(data['map_size'])}, the manifest and preset say {map_size}")
    if not np.isclose(float(data["srpm_window_m"]), srpm_window_m):
        raise UserError(f"{path}: S-RPM window {float(data['srpm_window_m'])} m, the manifest says {srpm_window_m} m")
    n = len(data["grasped"])
    for key in MAP_KEYS:
        if data[key].shape != (n, map_size, map_size):
            raise UserError(f"{path}: {key} has shape {data[key].shape}, expected ({n}, {map_size}, {map_size})")
    for key, dim in VECTOR_KEYS.items():
        if data[key].shape != (n, dim):
            raise UserError(f"{path}: {key} has shape {data[key].shape}, expected ({n}, {dim})")
    if data["split"].shape != (n,) or not np.isin(data["split"], (0, 1, 2)).all():
        raise UserError(f"{path}: split must hold one of 0, 1, 2 per instance")
    keep = data["grasped"].astype(bool)  # a missed grasp teaches none of the three nets
    return {k: data[k][keep] for k in KEPT_KEYS + ("split",)}


def open_dataset(folder: Path, map_size: int, preset_name: str, max_instances: int | None = None,
                 on_shard: Callable[[int, int], None] | None = None) -> tuple[dict[str, SplitData], DatasetInfo]:
    """The dataset's train/validation/test splits (grasped instances only) and what identifies it.

    `max_instances` stops reading after that many grasped instances (in shard order), for quick runs.
    `on_shard(done, total)` reports progress."""
    folder = Path(folder)
    manifest, manifest_sha = read_manifest(folder, map_size, preset_name)
    manifest_path = folder / "manifest.json"
    window_m = float(manifest["srpm_window_m"])
    parts: list[dict[str, np.ndarray]] = []
    stored = 0
    entries = sorted(manifest["shards"], key=lambda e: e.get("index", 0) if isinstance(e, dict) else 0)
    for i, entry in enumerate(entries):
        path = _shard_path(folder, entry, manifest_path)
        part = read_shard(path, entry.get("sha256"), map_size, window_m)
        if max_instances is not None:
            part = {k: v[: max(0, max_instances - stored)] for k, v in part.items()}
        stored += len(part["split"])
        parts.append(part)
        if on_shard:
            on_shard(i + 1, len(entries))
        if max_instances is not None and stored >= max_instances:
            break
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    splits = {}
    for code, name in enumerate(SPLITS):
        rows = merged["split"] == code
        splits[name] = SplitData({k: merged[k][rows] for k in KEPT_KEYS})
    for name in ("train", "validation"):
        if len(splits[name]) == 0:
            raise UserError(f"{manifest_path}: no grasped {name} instances"
                            f"{' within --max-instances' if max_instances else ''}; generate more data")
    config = manifest.get("config", {}) if isinstance(manifest.get("config"), dict) else {}
    info = DatasetInfo(folder, manifest_sha, str(manifest.get("software_version", "unknown")),
                       _map_config(manifest, map_size, window_m),
                       bool(config.get("scene", {}).get("keep_other_rope", False)),
                       str(config.get("primitive", "igp")))
    return splits, info


def _map_config(manifest: dict, map_size: int, window_m: float) -> MapConfig:
    """The maps' configuration the data was made with (datagen records it whole: the blob width of the
    labels and the reach of r must be the policy's too), else the defaults at the manifest's size."""
    described = manifest.get("config", {}).get("map_config", {}) if isinstance(manifest.get("config"), dict) else {}
    known = {f.name for f in fields(MapConfig)}
    values = {k: v for k, v in described.items() if k in known} if isinstance(described, dict) else {}
    return MapConfig(**{**values, "size": map_size, "srpm_window_m": window_m})
