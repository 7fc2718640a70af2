"""``params.yaml`` read one way: the document once, each section a validated type, one error class.

``params.yaml`` holds every knob of ``dvc repro``. ``dvc.yaml`` hands ``protocol`` and the ``simulate``,
``dataset`` and ``closed_loop`` values to their stages as command-line options; the stages that read their own
section (sweep, cluster, policy, release, report) take it from here: :func:`load_params` reads the file (absent:
every default) and each section is checked when a stage asks for it, so a bad ``sweep:`` never stops
``ladpipe release``. A problem is one :class:`~ladpipe.errors.UsageError` line, as for a bad option: it names the
file, every bad key of the section, and the fix.

The sweep's section type is :class:`ladpipe.learn.config.SweepParams` (the learning code documents each knob
beside its use), built from this reader's ``section("sweep")`` by :func:`ladpipe.learn.config.sweep_params`:
this module sits below the stages and imports none of them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ladpipe.errors import UsageError
from ladpipe.yamlfile import read_yaml

__all__ = [
    "DEFAULT_MAX_STD_SHARE",
    "DEFAULT_PROTOCOL",
    "EXECUTORS",
    "ClusterParams",
    "Params",
    "PolicyParams",
    "ReleaseParams",
    "ReportParams",
    "load_params",
]

#: The protocol a params.yaml without ``protocol`` selects.
DEFAULT_PROTOCOL = "generalisation-2019"
#: Where the sweep's cells may run (``cluster.executor``, ``ladpipe sweep --executor``).
EXECUTORS = ("local", "dask")
#: ``policy.max_std_share`` where params.yaml leaves it out: the chair falls back where a GP's std is above
#: half its prior std (the training data explain less than three quarters of the prior variance there).
DEFAULT_MAX_STD_SHARE = 0.5

_NAME = re.compile(r"[a-z0-9][a-z0-9-]*[a-z0-9]")


def _unknown(section: Mapping[str, Any], known: tuple[str, ...], name: str) -> list[str]:
    return [f"unknown key {name}.{k} (known: {', '.join(known)})" for k in section if k not in known]


class PolicyParams:
    """The ``policy:`` section: the artifact's name and version, the cell to ship (null: the sweep's selection),
    its hyper-parameters and limits, and the share of the prior std past which the chair falls back."""

    KEYS = ("name", "version", "reducer", "model", "hyper", "limits", "max_std_share")

    def __init__(self, doc: Mapping[str, Any], path: Path | None = None) -> None:
        from ladpipe.runtime.format import SEMVER

        problems = _unknown(doc, self.KEYS, "policy")
        self.name = str(doc.get("name", "assist-policy"))
        self.version = str(doc.get("version", "0.1.0"))
        self.reducer: str | None = doc.get("reducer")
        self.model: str | None = doc.get("model")
        for key in ("reducer", "model"):
            if doc.get(key) is not None and not isinstance(doc.get(key), str):
                problems.append(f"policy.{key} must be a name or null, got {doc.get(key)!r}")
        self.hyper: dict[str, Any] | None = doc.get("hyper")
        if self.hyper is not None and not isinstance(self.hyper, dict):
            problems.append(f"policy.hyper must map hyper-parameters to values or be null, got {self.hyper!r}")
        self.limits: dict[str, list[float]] | None = doc.get("limits")
        share = doc.get("max_std_share", DEFAULT_MAX_STD_SHARE)
        self.max_std_share: float | None = None
        if share is not None:
            if isinstance(share, bool) or not isinstance(share, int | float) or not 0 < share <= 1:
                problems.append(f"policy.max_std_share {share!r} must be a share in (0, 1] or null")
            else:
                self.max_std_share = float(share)
        if not _NAME.fullmatch(self.name):
            problems.append(f"policy.name {self.name!r} must be lower-case letters, digits and dashes")
        if not SEMVER.fullmatch(self.version):
            problems.append(f"policy.version {self.version!r} is not a semantic version (X.Y.Z)")
        if self.limits is not None and not (
            isinstance(self.limits, dict)
            and all(
                isinstance(v, list) and len(v) == 2 and float(v[0]) < float(v[1])
                for v in self.limits.values()
            )
        ):
            problems.append("policy.limits must map a target to [low, high] with low < high")
        if problems:
            raise UsageError("; ".join(problems), path=path, fix="fix the policy: section of params.yaml")


@dataclass(frozen=True)
class ClusterParams:
    """The ``cluster:`` section: where the sweep's cells run (results do not depend on it)."""

    executor: str = "local"           # one of EXECUTORS
    scheduler: str | None = None      # tcp://HOST:8786 for dask


@dataclass(frozen=True)
class ReleaseParams:
    """The ``release:`` section: the lab's private signing key (``~`` expanded), which must lie outside the
    repository (``ladpipe release`` checks where it lies)."""

    key: Path | None = None


@dataclass(frozen=True)
class ReportParams:
    """The ``report:`` section: where the report finds each stage's output (relative to the working folder
    unless absolute); every key is optional."""

    sessions: Path = Path("data/raw/sessions.yaml")
    ingested: Path = Path("data/ingested")
    synced: Path = Path("data/synced")
    dataset: Path = Path("data/dataset")
    sweep: Path = Path("reports/sweep")
    artifact: Path = Path("models/assist-policy")
    closed_loop: Path = Path("data/closed_loop/sessions.yaml")


@dataclass(frozen=True)
class Params:
    """A params.yaml document (``path``: where it was read, for the messages); each section is a property,
    validated when asked for."""

    doc: Mapping[str, Any]
    path: Path | None = None

    def section(self, key: str, *, fix: str | None = None) -> dict[str, Any]:
        """The mapping under ``key`` (empty where absent or null); anything else is refused."""
        value = self.doc.get(key)
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise UsageError(f"'{key}' must be a mapping", path=self.path,
                             fix=fix or f"see the {key}: section of params.yaml")
        return value

    @property
    def protocol(self) -> str:
        """The selected protocol: a name in ``pipelines/`` or a path (as ``--protocol`` takes it)."""
        value = self.doc.get("protocol", DEFAULT_PROTOCOL)
        if not isinstance(value, str) or not value:
            raise UsageError(f"'protocol' must be a protocol name or file, got {value!r}", path=self.path,
                             fix=f"e.g. protocol: {DEFAULT_PROTOCOL}")
        return value

    @property
    def policy(self) -> PolicyParams:
        return PolicyParams(self.section("policy"), self.path)

    @property
    def cluster(self) -> ClusterParams:
        fix = "e.g. cluster: {executor: dask, scheduler: tcp://host:8786}"
        doc = self.doc.get("cluster") or {}
        if not isinstance(doc, dict) or set(doc) - {"executor", "scheduler"}:
            raise UsageError("'cluster' must be a mapping with executor and scheduler", path=self.path, fix=fix)
        executor, scheduler = doc.get("executor") or "local", doc.get("scheduler")
        if executor not in EXECUTORS:
            raise UsageError(f"unknown cluster.executor {executor!r}", path=self.path,
                             fix=f"use one of {', '.join(EXECUTORS)}")
        if scheduler is not None and not (isinstance(scheduler, str) and scheduler):
            raise UsageError(f"cluster.scheduler must be an address or null, got {scheduler!r}", path=self.path,
                             fix=fix)
        return ClusterParams(executor=str(executor), scheduler=scheduler)

    @property
    def release(self) -> ReleaseParams:
        doc = self.section("release")
        problems = _unknown(doc, ("key",), "release")
        key = doc.get("key")
        if key is not None and not (isinstance(key, str) and key):
            problems.append(f"release.key must be the path of a private key or null, got {key!r}")
        if problems:
            raise UsageError("; ".join(problems), path=self.path, fix="see the release: section of params.yaml")
        return ReleaseParams(key=Path(key).expanduser() if key else None)

    @property
    def report(self) -> ReportParams:
        doc = self.section("report")
        known = tuple(f.name for f in fields(ReportParams))
        problems = _unknown(doc, known, "report")
        problems += [f"report.{k} must be a path, got {v!r}" for k, v in doc.items()
                     if k in known and not (isinstance(v, str) and v)]
        if problems:
            raise UsageError("; ".join(problems), path=self.path, fix="give each report: key a path")
        return ReportParams(**{k: Path(v) for k, v in doc.items()})


def load_params(path: str | Path | None) -> Params:
    """The params file at ``path`` (absent, or ``None``: every default); a file that is not a YAML mapping is
    refused."""
    if path is None:
        return Params({})
    path = Path(path)
    try:
        doc = read_yaml(path, UsageError, fix="fix the YAML")
    except FileNotFoundError:
        return Params({}, path)
    if doc is None:
        return Params({}, path)
    if not isinstance(doc, dict):
        raise UsageError("params.yaml must be a mapping of sections", path=path, fix="see the project's params.yaml")
    return Params(doc, path)
