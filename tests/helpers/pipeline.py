"""The lab's pipeline on simulated sessions, with ladpipe's own simulator and stages: simulate -> ingest ->
sync -> dataset under one root folder (``raw/``, ``ingested/``, ``synced/``, ``dataset/``), and the simulator's
truth to score the result against."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import yaml

from ladpipe import sim
from ladpipe.dataset import build_dataset
from ladpipe.ingest import ingest_inputs
from ladpipe.protocol import PIPELINES_DIR, Protocol, load_protocol
from ladpipe.sim.config import DemonstratorConfig, SimConfig
from ladpipe.sync import sync_all

#: Train on course A, test on course B: two short sessions (train-A, train-B) make a whole dataset.
SPLIT_A_B = {"key": "course", "train": ["A"], "test": ["B"], "exclude_roles": ["practice"]}


@dataclass(frozen=True)
class Simulated:
    """A simulated experiment, ingested: ``root/raw`` (the logs and ``sessions.yaml``) and ``root/ingested``."""

    root: Path
    manifest: Path
    truth: dict[str, dict[str, Any]]  # session id -> its ``sim:`` block in sessions.yaml

    @property
    def ingested(self) -> Path:
        return self.root / "ingested"


@dataclass(frozen=True)
class Experiment(Simulated):
    """:class:`Simulated`, synced into ``root/synced`` and made a dataset in ``root/dataset`` by ``protocol``."""

    protocol: Protocol
    dataset: Path

    @property
    def synced(self) -> Path:
        return self.root / "synced"


def simulate_and_ingest(
    root: Path, *, minutes: float, seed: int, sessions: list[str], config: SimConfig | None = None
) -> Simulated:
    """Simulate ``sessions`` (``minutes`` each training session, ``seed``, ``config``) into ``root/raw`` and
    ingest them, strictly, into ``root/ingested``."""
    manifest = sim.simulate_experiment(root / "raw", minutes=minutes, seed=seed, plots=False, sessions=sessions,
                                       config=config)
    ingest_inputs([manifest], root / "ingested", strict=True, msg_dirs=[], progress=False)
    truth = {s["id"]: s["sim"] for s in yaml.safe_load(manifest.read_text())["sessions"]}
    return Simulated(root=root, manifest=manifest, truth=truth)


def write_a_b_protocol(folder: Path) -> Path:
    """The 2019 protocol with the :data:`SPLIT_A_B` split, written to ``folder/proto.yaml``; returns that file."""
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["split"] = dict(SPLIT_A_B)
    path = folder / "proto.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def sync_and_build(root: Path, protocol: Protocol, name: str = "") -> Path:
    """Sync ``root/ingested`` into ``root/synced[-name]`` and build ``root/dataset[-name]`` (help weight 2);
    returns the dataset folder. ``name`` keeps a second pairing (another delay, another protocol) beside."""
    suffix = f"-{name}" if name else ""
    sync_all(root / "ingested", root / f"synced{suffix}", protocol)
    return build_dataset(root / f"synced{suffix}", root / f"dataset{suffix}", protocol, help_weight=2.0)


def simulated_dataset(
    root: Path,
    *,
    minutes: float,
    seed: int,
    sessions: list[str],
    protocol: str | None = None,
    config: SimConfig | None = None,
) -> Experiment:
    """simulate -> ingest -> sync -> dataset under ``root``. ``protocol``: a name in ``pipelines/``; by default
    the 2019 protocol trained on course A and tested on B (:func:`write_a_b_protocol`)."""
    run = simulate_and_ingest(root, minutes=minutes, seed=seed, sessions=sessions, config=config)
    loaded = load_protocol(protocol if protocol is not None else write_a_b_protocol(root))
    dataset = sync_and_build(root, loaded)
    return Experiment(root=run.root, manifest=run.manifest, truth=run.truth, protocol=loaded, dataset=dataset)


def truth_rmse(dataset: Path, split: str) -> float:
    """RMSE of the simulator's true demonstrator function against the dataset's target on the ``split`` rows."""
    info = json.loads((dataset / "info.json").read_text())
    df = pl.read_parquet(dataset / info["data_file"]).filter(pl.col("split") == split)
    f = sim.demonstrator_function(
        np.stack(df["scan"].to_numpy()), df["gaze_yaw"].to_numpy(), df["user_ang"].to_numpy(), DemonstratorConfig()
    )
    return float(np.sqrt(np.mean((f - df["assist_ang"].to_numpy()) ** 2)))


def wandering_pipeline(
    root: Path, seed: int, swing_s: float, periods_s: tuple[float, float] = (40.0, 11.0), minutes: float = 3.0
) -> dict[str, Any]:
    """Simulate courses A and B with a delay wandering ``swing_s`` about 0.28 s (slow and faster periods),
    ingest, sync (the delay estimated) and build the dataset (course A trains, B tests); what the tests read
    back. ``benchmarks/bench_wandering_delay.py`` runs the same."""
    base = SimConfig()
    wander = dataclasses.replace(
        base.demonstrator, delay=0.28, delay_swing=swing_s, delay_slow_period=periods_s[0],
        delay_fast_period=periods_s[1],
    )
    cfg = dataclasses.replace(base, demonstrator=wander)
    exp = simulated_dataset(root, minutes=minutes, seed=seed, sessions=["train-A", "train-B"], config=cfg)
    return {"root": exp.root, "protocol": exp.protocol, "dataset": exp.dataset, "truth": exp.truth}
