"""Checkpoints of GPN, PPN and DPN, and the trio the learned policy decides with.

A checkpoint holds the weights and what they only fit: the preset (with its architecture), the map
configuration, the software version and the dataset they came from. Loading checks all of it, so a
checkpoint from another preset, version or map size ends in one line naming the file and the
`deri train` command that makes a fitting one.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from app.core.errors import UserError
from app.core.provenance import provenance, software_version
from app.perception.maps import MapConfig
from app.policy.nets.models import INPUT_CHANNELS, NET_NAMES, build_net, for_inference
from app.policy.nets.onnx_nets import OnnxNet, export_onnx, load_onnx, onnx_path
from app.policy.nets.presets import PRESETS, Preset

CHECKPOINT_FORMAT = 1


def checkpoint_path(folder: Path, net: str) -> Path:
    return Path(folder) / f"{net}.pt"


def train_command(net: str, folder: Path, preset: str) -> str:
    return f"deri train {net} --data DATASET --preset {preset} --out {folder}"


def save_checkpoint(path: Path, net: str, model: nn.Module, preset: Preset, map_config: MapConfig,
                    dataset: dict, metrics: dict, epoch: int) -> None:
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    payload = {"format": CHECKPOINT_FORMAT, "net": net, "preset": preset.name,
               "architecture": preset.architecture(), "map_config": asdict(map_config),
               "software_version": software_version(), "provenance": provenance(), "dataset": dataset,
               "metrics": metrics,
               "epoch": epoch, "state_dict": state}
    tmp = path.with_suffix(".pt.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # a reader never sees half a checkpoint


def save_untrained_models(folder: Path, seed: int = 0, preset_name: str = "cpu") -> Path:
    """GPN, PPN and DPN with their initial weights: for tests and benchmarks that need the policy's
    machinery, not its skill."""
    torch.manual_seed(seed)
    preset = PRESETS[preset_name]
    for net in NET_NAMES:
        save_checkpoint(checkpoint_path(folder, net), net, build_net(net, preset), preset,
                        MapConfig(size=preset.map_size), dataset={"name": "random init"}, metrics={}, epoch=0)
    return folder


def load_checkpoint(path: Path, net: str, preset: str | None = None) -> tuple[nn.Module, dict]:
    """The net in eval mode and the checkpoint's metadata; UserError naming the file if it does not fit."""
    path = Path(path)
    remake = train_command(net, path.parent, preset or "cpu")
    if not path.is_file():
        raise UserError(f"{path}: missing; make it with `{remake}`")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a damaged or foreign file
        raise UserError(f"{path}: not a readable checkpoint ({type(exc).__name__}); remake it with `{remake}`") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else None
        raise UserError(f"{path}: checkpoint format {found!r}, this version reads {CHECKPOINT_FORMAT}; "
                        f"remake it with `{remake}`")
    if payload.get("net") != net:
        raise UserError(f"{path}: holds a {payload.get('net')} checkpoint, expected {net}; remake it with `{remake}`")
    name = payload.get("preset")
    wanted = preset or name
    remake = train_command(net, path.parent, wanted if wanted in PRESETS else "cpu")
    if preset is not None and name != preset:
        raise UserError(f"{path}: trained with preset {name}, expected {preset}; remake it with `{remake}`")
    if name not in PRESETS or PRESETS[name].architecture() != payload.get("architecture"):
        raise UserError(f"{path}: preset {name} differs from this version's preset of that name; "
                        f"remake it with `{remake}`")
    if payload.get("software_version") != software_version():
        raise UserError(f"{path}: made by deri {payload.get('software_version')}, this is deri {software_version()}; "
                        f"remake it with `{remake}`")
    map_size = payload.get("map_config", {}).get("size")
    if map_size != PRESETS[name].map_size:
        raise UserError(f"{path}: map size {map_size} does not match preset {name} ({PRESETS[name].map_size}); "
                        f"remake it with `{remake}`")
    model = build_net(net, PRESETS[name])
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise UserError(f"{path}: weights do not fit the {net} of preset {name} ({str(exc).splitlines()[0]}); "
                        f"remake it with `{remake}`") from None
    broken = [k for k, v in payload["state_dict"].items()
              if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if broken:  # a diverged training run: such a net decides nonsense without a word
        raise UserError(f"{path}: {len(broken)} weight tensor(s) hold NaN or infinity (first: {broken[0]}); "
                        f"remake it with `{remake}`")
    model.eval()
    meta = {k: v for k, v in payload.items() if k != "state_dict"}
    return model, meta


@dataclass
class IGPModels:
    """GPN, PPN and DPN of one preset, ready for decisions; each call evaluates a whole batch without
    grads. DeRi-Bot's trio has no GPN (gpn None: its rope end is held, nothing is grasped). On the CPU a net runs in onnxruntime where its checkpoint has an ONNX file made from it
    (app/policy/nets/onnx_nets.py), else in torch (models.for_inference)."""

    preset: Preset
    map_config: MapConfig
    gpn: nn.Module | None
    ppn: nn.Module
    dpn: nn.Module
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    metadata: dict = field(default_factory=dict)  # per net: the checkpoint's metadata
    onnx: dict[str, OnnxNet] = field(default_factory=dict)  # the nets that run in onnxruntime

    @property
    def dpn_sees_every_rope(self) -> bool:
        """DPN learned from s with a second agent's rope in it (its data kept it): show it every rope."""
        return bool(self.metadata.get("dpn", {}).get("dataset", {}).get("keeps_other_rope", False))

    def runtime(self, net: str) -> str:
        return "onnxruntime" if net in self.onnx else f"torch ({self.device.type})"

    def _run(self, net: str, batch: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(batch, dtype=torch.float32)
        w = self.map_config.size
        if x.ndim != 4 or x.shape[1] != INPUT_CHANNELS[net] or x.shape[2:] != (w, w):
            raise ValueError(f"{net} expects (B, {INPUT_CHANNELS[net]}, {w}, {w}) inputs, got {tuple(x.shape)}")
        if net in self.onnx:
            return torch.from_numpy(self.onnx[net](x.numpy()))
        if getattr(self, net) is None:
            raise ValueError(f"{net} is not among these models (DeRi-Bot's have none: nothing is grasped)")
        with torch.no_grad():  # the nets are channels-last (models.for_inference): so are their inputs
            x = x.to(self.device).contiguous(memory_format=torch.channels_last)
            return getattr(self, net)(x).float().cpu()

    def grasp_probabilities(self, gpn_batch: torch.Tensor | np.ndarray) -> np.ndarray:
        """(B, w, w) probability of each camera-map pixel being the grasp point."""
        return torch.sigmoid(self._run("gpn", gpn_batch)).numpy()

    def pull_points(self, ppn_batch: torch.Tensor | np.ndarray) -> np.ndarray:
        """(B, 3) pull points, base frame, metres."""
        return self._run("ppn", ppn_batch).numpy()

    def outcome_maps(self, dpn_batch: torch.Tensor | np.ndarray) -> np.ndarray:
        """(B, w, w) predicted S-RPM of the box after each action (in the box's window before it)."""
        return torch.sigmoid(self._run("dpn", dpn_batch)).numpy()


def load_models(folder: Path, preset: str | None = None, map_config: MapConfig | None = None,
                device: str | torch.device = "cpu", threads: int | None = None,
                nets: tuple[str, ...] = NET_NAMES) -> IGPModels:
    """The checkpoints of `nets` (gpn.pt, ppn.pt and dpn.pt; DeRi-Bot's: ppn and dpn) from `folder`,
    checked against each other and, if given, the preset and the map configuration the caller builds
    its inputs with. On the CPU, onnxruntime runs its nets on `threads` threads (default: torch's
    setting, which the nets that torch runs use)."""
    folder = Path(folder)
    nets = tuple(n for n in NET_NAMES if n in nets)
    loaded, metas = {}, {}
    for net in nets:
        loaded[net], metas[net] = load_checkpoint(checkpoint_path(folder, net), net, preset)
    first_net = nets[0]
    first = metas[first_net]
    together = train_command("all" if "gpn" in nets else ",".join(nets), folder, first["preset"])
    for net in nets[1:]:
        for key in ("preset", "map_config"):
            if metas[net][key] != first[key]:
                raise UserError(f"{checkpoint_path(folder, net)}: {key} {metas[net][key]} differs from "
                                f"{first_net}.pt's {first[key]}; retrain them together with `{together}`")
    known = {f.name for f in fields(MapConfig)}
    stored = MapConfig(**{k: v for k, v in first["map_config"].items() if k in known})
    if map_config is not None and (map_config.size, map_config.srpm_window_m) != (stored.size, stored.srpm_window_m):
        raise UserError(f"{checkpoint_path(folder, first_net)}: trained on {stored.size} x {stored.size} maps with a "
                        f"{stored.srpm_window_m} m S-RPM window, but the maps here are {map_config.size} x "
                        f"{map_config.size} with {map_config.srpm_window_m} m; retrain with "
                        f"`{together}` on data of these maps")
    device = torch.device(device)
    onnx = {}
    if device.type == "cpu":
        threads = threads or torch.get_num_threads()
        onnx = {net: s for net in nets if (s := load_onnx(checkpoint_path(folder, net), threads)) is not None}
    ready = {n: for_inference(loaded[n].to(device)) if n in loaded else None for n in NET_NAMES}
    return IGPModels(PRESETS[first["preset"]], stored, ready["gpn"], ready["ppn"], ready["dpn"], device=device,
                     metadata=metas, onnx=onnx)


def export_onnx_models(folder: Path) -> tuple[list[Path], list[Path]]:
    """(written, already current): NET.onnx beside each of the folder's checkpoints (what `deri train`
    writes at its end), leaving alone those already made from the checkpoint as it is."""
    written, current = [], []
    for net in NET_NAMES:
        path = checkpoint_path(folder, net)
        if net == "gpn" and not path.exists() and checkpoint_path(folder, "ppn").exists():
            continue  # DeRi-Bot's folder: PPN and DPN only
        model, meta = load_checkpoint(path, net)
        try:
            if load_onnx(path, threads=1) is not None:
                current.append(onnx_path(path))
                continue
        except UserError:  # damaged: made again
            pass
        written.append(export_onnx(model, net, path, meta["map_config"]["size"]))
    return written, current
