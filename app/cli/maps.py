"""`deri maps`: write what the networks see, the five maps of each agent, as one PNG sheet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from app.core.errors import UserError
from app.perception.maps import MapConfig, make_maps
from app.perception.segmentation import ColourThresholds, segment
from app.perception.state import perceive
from app.core.settings import Settings
from app.cli.common import default_out


def maps(
    fake: bool = typer.Option(False, "--fake", help="Look at a freshly drawn MuJoCo world."),
    seed: int = typer.Option(0, "--seed", min=0, help="Which fake world."),
    agents: int = typer.Option(2, "--agents", min=1, max=6),
    size: int = typer.Option(64, "--size", min=16, max=512, help="Map side w."),
    window: float = typer.Option(2.0, "--window", min=0.2, help="Side of the S-RPM window (m)."),
    out: Path = typer.Option(default_out("maps"), "--out"),
) -> None:
    """Write d, s, r, v and p of every agent to maps.png (and the arrays to maps.npz)."""
    if not fake:
        raise UserError("deri maps needs --fake for now: on the rig, `deri run --save-maps` is not built yet")
    from app.cli.common import console, prepare_out
    from app.reporting.map_sheet import plot_map_sheet
    from app.rig.rig import RigRequest
    from app.rig.devices import open_episode

    prepare_out(out)
    config = MapConfig(size=size, srpm_window_m=window)
    thresholds = ColourThresholds()
    per_agent, frames, arrays = [], [], {}
    with open_episode(RigRequest(fake=True, n_agents=agents), Settings(), seed) as rig:
        for i, agent in enumerate(rig.agents):
            frame = agent.camera.read()
            view = perceive(frame, agent.calibration, thresholds)
            if view.box_base is None:
                raise UserError(f"agent {i} does not see the box in world {seed}; try another --seed")
            target = (np.linalg.inv(agent.calibration.T_world_base) @ np.array([*rig.target_world, 0.0, 1.0]))[:2]
            m = make_maps(frame, segment(frame, thresholds, agent.calibration), agent.calibration, view.box_base, target, config)
            per_agent.append(m)
            frames.append(frame.rgb)
            arrays.update({f"agent{i}_{k}": getattr(m, k) for k in ("depth", "labels", "reach", "rpm", "srpm")})
    np.savez_compressed(out / "maps.npz", **arrays)
    plot_map_sheet(per_agent, frames, out / "maps.png", title=f"fake world {seed}: what the networks see")
    console.print(f"wrote {out / 'maps.png'} and {out / 'maps.npz'} ({agents} agent(s), {size} x {size})")
