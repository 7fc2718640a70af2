"""Write a fitted pipeline as a policy artifact: ``.npz`` arrays plus ``manifest.json``, atomically.

Before the folder replaces an old one, the exporter loads it back with the runtime (verification included) and
checks the runtime's predictions against the in-memory pipeline's on probe rows, so an artifact that would
drive
differently from what was evaluated is never written.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.artifacts.convert import convert_pipeline
from ladpipe.artifacts.schema import validate_manifest
from ladpipe.errors import DataError
from ladpipe.io import atomic_dir, sha256_file, write_npz
from ladpipe.runtime.format import FORMAT_NAME, FORMAT_VERSION, MANIFEST, content_hash
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.runtime.verify import read_artifact

__all__ = ["PARITY_RTOL", "export_policy", "parity_error"]

#: Largest relative difference allowed between the artifact and the in-memory pipeline.
PARITY_RTOL = 1e-6


def parity_error(expected: npt.ArrayLike, got: npt.ArrayLike) -> float:
    """Largest ``|got - expected| / max(|expected|, 1e-12 + typical scale)`` over all entries."""
    e = np.asarray(expected, dtype=np.float64).reshape(np.shape(got))
    g = np.asarray(got, dtype=np.float64)
    scale = np.maximum(np.abs(e), 1e-9 * max(1.0, float(np.max(np.abs(e))) if e.size else 1.0))
    return float(np.max(np.abs(g - e) / scale)) if e.size else 0.0


def export_policy(
    pipeline: Any,
    out: Path,
    *,
    meta: Mapping[str, Any],
    probe: npt.NDArray[np.float64],
    inputs: Sequence[str | Path] = (),
) -> Path:
    """Export ``pipeline`` (fitted, taking ``probe.shape[1]`` features) to ``out`` with the manifest fields in
    ``meta`` (name, version, created, git, protocol, features, target, limits, uncertainty, reducer, model,
    dataset, split, metrics, libraries). ``probe`` rows are used for the parity check; ``inputs``, the
    command's inputs, which ``out`` must be apart from (:func:`ladpipe.io.claim`)."""
    n_in = int(probe.shape[1])
    steps, heads = convert_pipeline(pipeline, n_in)
    with atomic_dir(out, inputs=inputs) as tmp:
        specs: dict[str, list[dict[str, Any]]] = {"steps": [], "heads": []}
        for kind, items in (("steps", steps), ("heads", heads)):
            for i, (spec, arrays) in enumerate(items):
                fname = f"{kind[:-1]}{i}-{spec['op']}.npz"
                write_npz(tmp / fname, arrays)
                specs[kind].append({**spec, "file": fname})
        files = sorted(
            ({"path": p.name, "sha256": sha256_file(p), "size": p.stat().st_size} for p in tmp.glob("*.npz")),
            key=lambda f: str(f["path"]),
        )
        expected = np.asarray(pipeline.predict(probe), dtype=np.float64).reshape(probe.shape[0], -1)
        manifest: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            **{
                k: meta[k]
                for k in (
                    "name",
                    "version",
                    "created",
                    "git",
                    "protocol",
                    "features",
                    "target",
                    "sampling",
                    "alignment",
                    "limits",
                    "uncertainty",
                    "dataset",
                    "split",
                    "metrics",
                    "libraries",
                )
            },
            "pipeline": {
                "reducer": meta["reducer"],
                "model": meta["model"],
                "n_features_in": n_in,
                "n_outputs": int(expected.shape[1]),
                **specs,
            },
            "files": files,
        }
        manifest["content_hash"] = content_hash(manifest)
        validate_manifest(manifest)
        (tmp / MANIFEST).write_text(
            json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8"
        )
        # checked whole and loaded as the chair parses it; signed later, with `ladpipe sign`
        policy = AssistPolicy.from_verified(read_artifact(tmp), tmp)
        got, _ = policy.predict_features(probe)
        err = parity_error(expected, got)
        if not err <= PARITY_RTOL:
            raise DataError(
                f"the exported policy differs from the fitted pipeline by {err:.2e} (relative)",
                path=out,
                fix="this is an exporter bug for this model family; report it",
            )
    return out
