"""Protocols as data: which topics play which role, the grid, features, target, filters and split.

A protocol is a YAML file in ``pipelines/``. ``load_protocol`` accepts a path or a bare name (looked up in the
project's ``pipelines/`` folder) and validates every field, collecting all problems before raising once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ladpipe.errors import ProtocolError
from ladpipe.topics import topic_problem
from ladpipe.yamlfile import read_yaml

__all__ = [
    "KEYS", "PIPELINES_DIR", "ROLES", "Alignment", "Flag", "Marker", "Protocol", "Split", "Trials", "load_protocol",
]

PIPELINES_DIR = Path(__file__).resolve().parent.parent / "pipelines"

#: Topic roles a protocol may name; ``scans`` is a list, the others one topic each.
ROLES = ("scans", "tf_static", "gaze", "user_cmd", "assist_cmd", "help", "joint_cmd", "odom")
#: Columns of the synced table that can be features or targets (``scan`` expands to the merged beams).
COLUMNS = (
    "scan",
    "gaze_yaw",
    "user_lin",
    "user_ang",
    "assist_lin",
    "assist_ang",
    "joint_lin",
    "joint_ang",
    "help",
    "x",
    "y",
    "yaw",
    "min_range",
)


@dataclass(frozen=True)
class Split:
    """Which sessions train and which test, keyed by a sessions-manifest field (``course`` by default)."""

    key: str = "course"
    train: tuple[str, ...] = ("A", "B")
    test: tuple[str, ...] = ("C",)
    exclude_roles: tuple[str, ...] = ("practice",)
    #: Optional lap-based split (the 2016 one-shot protocol): laps listed here override ``train``/``test``.
    practice_laps: tuple[int, ...] = ()
    train_laps: tuple[int, ...] = ()
    test_laps: tuple[int, ...] = ()

    def assign(self, keys: Mapping[str, Any]) -> tuple[str | None, str]:
        """``("train" | "test" | None, why)`` for the session with sessions-manifest ``keys``; ``None`` means
        excluded (practice, unlisted). Laps decide where the split lists any (the one-shot protocol), else
        the split key (``course``). Sync (which sessions estimate the delay) and the dataset ask here alike."""
        role = str(keys.get("role"))
        if role in self.exclude_roles:
            return None, f"role {role!r} excluded by the protocol"
        if self.train_laps or self.test_laps or self.practice_laps:
            lap = keys.get("lap")
            lap = None if lap is None else int(lap)
            return _pick(lap, ((None, self.practice_laps), ("train", self.train_laps), ("test", self.test_laps)),
                         "lap")
        value = keys.get(self.key)
        return _pick(None if value is None else str(value), (("train", self.train), ("test", self.test)), self.key)


def _pick(
    value: Any, choices: tuple[tuple[str | None, tuple[Any, ...]], ...], what: str
) -> tuple[str | None, str]:
    for label, values in choices:
        if value is not None and value in values:
            return label, f"{what} {value} -> {label or 'excluded'}"
    return None, f"{what} {value!r} is in no split"


@dataclass(frozen=True)
class Alignment:
    """The demonstrator's reaction delay: estimated from the logs (``delay_ms: auto``, the default) or fixed.

    ``max_ms`` and ``step_ms`` bound and grid the candidate delays the estimate scans."""

    delay_ms: float | None = None  # None: estimate it
    max_ms: float = 600.0
    step_ms: float = 10.0

    @property
    def auto(self) -> bool:
        return self.delay_ms is None


@dataclass(frozen=True)
class Marker:
    """What marks a trial's start or finish in its log.

    ``first_motion`` (start: the first odometry pose ``Trials.motion_m`` from the first one, or turned
    ``Trials.motion_rad``), ``log_start`` / ``log_end`` (the odometry's first / last message: the recorder ran
    for the trial alone), ``topic`` (the first message on ``topic``; for the finish, the first after the start)
    or ``region`` (finish: the first odometry pose within ``radius`` of ``x``, ``y`` after the start)."""

    kind: str
    topic: str | None = None
    region: tuple[float, float, float] | None = None  #: x, y, radius (m, odometry frame)


@dataclass(frozen=True)
class Flag:
    """A topic whose rising edges count events (a bumper, a safety stop): ``value`` is a field expression
    (``ladpipe.runtime.fields``), ``data`` (std_msgs/Bool) by default."""

    topic: str
    value: str = "data"


@dataclass(frozen=True)
class Trials:
    """How a recorded trial is measured for Table II (protocol key ``trials``; every key optional).

    ``command``: the role whose angular command's jerk is reported (the executed ``joint_cmd``; ``user_cmd``
    where the protocol has none); ``fallback``: a topic of the policy's fallback reasons (std_msgs/String, empty
    when its prediction was used); ``bootstrap`` resamples (seeded by ``seed``) give the improvements' 95 %
    intervals; a trial recorded for ``timeout_s`` or longer by its finish counts as unfinished (stopped)."""

    start: Marker = field(default_factory=lambda: Marker("first_motion"))
    finish: Marker = field(default_factory=lambda: Marker("log_end"))
    motion_m: float = 0.01
    motion_rad: float = 0.02
    timeout_s: float | None = None
    safety_stop: Flag | None = None
    collision: Flag | None = None
    fallback: str | None = None
    command: str | None = None
    bootstrap: int = 2000
    seed: int = 0


@dataclass(frozen=True)
class Protocol:
    """A validated protocol. ``topics`` maps a role to its topic (``scans`` to several)."""

    name: str
    version: int
    rate_hz: float
    clock: str
    topics: dict[str, Any]
    states: tuple[str, ...]
    #: Per role, the oldest sample (ms) still used at a sample time (the latest at or before it).
    max_age_ms: dict[str, float]
    scan_beams: int
    base_frame: str
    features: tuple[str, ...]
    target: tuple[str, ...]
    bypass: dict[str, str]
    gaze_max_age_ms: float
    gaze_min_confidence: float
    split: Split
    scan_directions: int | None = None
    alignment: Alignment = field(default_factory=Alignment)
    #: Per role, synced column -> field expression (``ladpipe.runtime.fields``), where the protocol maps fields
    #: itself; other columns (and other roles) use the defaults by message type (``ladpipe.sync.streams``).
    mappings: dict[str, dict[str, str]] = field(default_factory=dict)
    #: Scanner mounts given by the protocol (``scan: mounts: {<topic>: {x, y, yaw}}``, m and rad in the base
    #: frame), for chairs that record no /tf_static; a scanner listed here is not looked up in the tf tree.
    scan_mounts: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    #: Roles built from the target at the same instant (the 2016 joint command): never features at the tick.
    target_derived: tuple[str, ...] = ()
    #: How recorded trials are measured (Table II).
    trials: Trials = field(default_factory=Trials)
    #: Roles the demonstrator publishes: the target's streams, taken at the tick (the first one present anchors
    #: the delayed features' sample times).
    demonstrator_roles: tuple[str, ...] = ("assist_cmd",)
    #: Roles stamped on another machine's clock, their offset and drift estimated and corrected; None (not
    #: given): a stamped stream counts as remote where its stamps lie far off the log clock (``ladpipe.sync``).
    remote_clock: tuple[str, ...] | None = None
    source: str = ""

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)

    @property
    def scan_topics(self) -> tuple[str, ...]:
        return tuple(self.topics["scans"])

    def topic(self, role: str) -> str:
        value = self.topics[role]
        return str(value)

    def read_topics(self) -> tuple[str, ...]:
        """Every topic a stage reads for this protocol: each role's, the transforms (``/tf_static``,
        ``/tf``: scanner mounts) and the trials' markers and flags; what ``ladpipe ingest --protocol`` keeps."""
        from ladpipe.runtime.frames import TF_TOPICS

        roles = [t for value in self.topics.values() for t in (value if isinstance(value, list) else [value])]
        trials = self.trials
        extra = [trials.start.topic, trials.finish.topic, trials.fallback,
                 *(f.topic for f in (trials.safety_stop, trials.collision) if f is not None)]
        return tuple(dict.fromkeys([*map(str, roles), *TF_TOPICS, *(t for t in extra if t)]))

    def stream_roles(self) -> list[str]:
        """Roles resampled onto the grid (everything but ``tf_static``), in a stable order."""
        return [r for r in ROLES if r in self.topics and r != "tf_static"]


def _resolve(spec: str | Path) -> Path:
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    return PIPELINES_DIR / f"{spec}.yaml"


def load_protocol(spec: str | Path) -> Protocol:
    """Load and validate a protocol from a path or a name in ``pipelines/``."""
    path = _resolve(spec)
    try:
        doc = read_yaml(path, ProtocolError, fix="see pipelines/generalisation-2019.yaml")
    except FileNotFoundError as err:
        known = sorted(p.stem for p in PIPELINES_DIR.glob("*.yaml"))
        raise ProtocolError(
            "protocol file not found", path=path, fix=f"known protocols: {', '.join(known)}"
        ) from err
    if not isinstance(doc, dict):
        raise ProtocolError(
            "a protocol must be a YAML mapping", path=path, fix="see pipelines/generalisation-2019.yaml"
        )
    return _validate(doc, path)


#: Bounds on the numbers a protocol gives, so that no value asks for unbounded work (a grid tick every
#: microsecond, a million candidate delays, a scan of a million beams) or means nothing (NaN, infinity).
MAX_RATE_HZ = 100.0
MAX_AGE_MS = 3_600_000.0
MAX_DELAY_MS = 10_000.0
MAX_DELAY_CANDIDATES = 2_000
MAX_BEAMS = 4096


def _number(value: Any, key: str, low: float, high: float, problems: list[str], *, low_ok: bool = True) -> float | None:
    """``value`` as a float in ``[low, high]`` (``(low, high]`` without ``low_ok``), or None after a problem."""
    number = _finite(value)
    if number is None or number > high or number < low or (number == low and not low_ok):
        side = "at least" if low_ok else "more than"
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
        problems.append(f"'{key}' must be a number {side} {low:g} and at most {high:g}, got {shown}")
        return None
    return number


def _finite(value: Any) -> float | None:
    """``value`` as a finite float, or None: not a number (a bool, text), NaN, infinite or too large."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _section(doc: dict[str, Any], key: str, problems: list[str]) -> dict[str, Any]:
    """The mapping under ``key`` (empty where absent), or empty after a problem where it is something else."""
    value = doc.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        problems.append(f"'{key}' must be a mapping, got {type(value).__name__}")
        return {}
    return value


def _names(value: Any, key: str, problems: list[str]) -> tuple[str, ...]:
    """A list of names (a bare name counts as a list of one)."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
        problems.append(f"'{key}' must be a list of names, got {value!r}")
        return ()
    return tuple(items)


def _labels(value: Any, key: str, problems: list[str]) -> tuple[str, ...]:
    """A list of key values such as courses (names or whole numbers; a bare one counts as a list of one)."""
    items = value if isinstance(value, list) else [value]
    if not all(isinstance(x, str | int) and not isinstance(x, bool) for x in items):
        problems.append(f"'{key}' must be a list of names, got {value!r}")
        return ()
    return tuple(str(x) for x in items)


def _roles(value: Any, key: str, problems: list[str]) -> tuple[str, ...]:
    """A list of topic roles (a bare one counts as a list of one), each one of :data:`ROLES`."""
    roles = _names(value, key, problems)
    for role in roles:
        if role not in ROLES:
            problems.append(f"'{key}' names unknown role {role!r} (known: {list(ROLES)})")
    return tuple(r for r in roles if r in ROLES)


#: Every top-level key a protocol may give (``tolerance_ms`` is ``max_age_ms``'s old name).
KEYS = ("name", "version", "rate_hz", "clock", "topics", "remote_clock", "demonstrator_roles", "states",
        "max_age_ms", "tolerance_ms", "alignment", "scan", "features", "target", "target_derived", "bypass",
        "filters", "split", "trials")


def _validate(doc: dict[str, Any], path: Path) -> Protocol:
    problems: list[str] = []
    for key in ("name", "rate_hz", "topics", "features", "target"):
        if key not in doc:
            problems.append(f"missing '{key}'")
    unknown = sorted(str(k)[:40] for k in doc if k not in KEYS)
    if unknown:
        problems.append(f"unknown keys {unknown} (known: {', '.join(KEYS)})")
    if problems:
        raise ProtocolError("; ".join(problems), path=path, fix="see pipelines/generalisation-2019.yaml")
    topics = doc["topics"]
    if not isinstance(topics, dict):
        problems.append("'topics' must map roles to topic names")
        topics = {}
    unknown_roles = sorted(set(map(str, topics)) - set(ROLES))
    if unknown_roles:
        problems.append(f"unknown topic roles {unknown_roles} (known: {list(ROLES)})")
    scans = topics.get("scans", [])
    if isinstance(scans, str):
        topics["scans"] = scans = [scans]
    if not scans:
        problems.append("'topics.scans' must list at least one LaserScan topic")
        topics["scans"] = scans = []
    elif not isinstance(scans, list | dict):  # a mapping: _split_mappings says scans take topic names
        problems.append(f"'topics.scans' must list LaserScan topics, got {scans!r}")
        topics["scans"] = scans = []
    topics, mappings = _split_mappings(topics, problems)
    for role, value in topics.items():
        for topic in value if role == "scans" else [value]:
            if (problem := topic_problem(topic)) is not None:
                problems.append(f"role {role!r}: {problem}")
    rate = _number(doc["rate_hz"], "rate_hz", 0.0, MAX_RATE_HZ, problems, low_ok=False) or 1.0
    clock = doc.get("clock", "log_time")
    if clock not in ("log_time", "header_stamp"):
        problems.append(f"'clock' must be log_time or header_stamp, got {clock!r}")
    features = _names(doc["features"] or [], "features", problems)
    target = _names(doc["target"] or [], "target", problems)
    for name in (*features, *target):
        if name not in COLUMNS and not name.startswith("scan"):
            problems.append(f"unknown feature/target column {name!r} (known: {list(COLUMNS)})")
    if not target:
        problems.append("'target' must name at least one column")
    states = _names(doc.get("states", ["help"]), "states", problems)
    if "tolerance_ms" in doc and "max_age_ms" in doc:
        problems.append("give 'max_age_ms' only ('tolerance_ms' is its old name)")
    ages = _section(doc, "max_age_ms" if "max_age_ms" in doc else "tolerance_ms", problems)
    tol: dict[str, float] = {}
    for k, v in ages.items():
        age = _number(v, f"max_age_ms.{k}", 0.0, MAX_AGE_MS, problems)
        if age is not None:
            tol[str(k)] = age
    alignment = _alignment(doc.get("alignment"), problems)
    trials = _trials(doc.get("trials"), topics, problems)
    derived = doc.get("target_derived") or []
    derived = list(_names(derived, "target_derived", problems))
    for role in derived:
        if role not in ROLES:
            problems.append(f"'target_derived' names unknown role {role!r} (known: {list(ROLES)})")
    scan = _section(doc, "scan", problems)
    mounts = _mounts(scan.get("mounts"), problems)
    beams = scan.get("beams", 360)
    if isinstance(beams, bool) or not isinstance(beams, int) or not 1 <= beams <= MAX_BEAMS:
        problems.append(f"'scan.beams' must be a whole number from 1 to {MAX_BEAMS}, got {beams!r}")
        beams = 360
    directions = scan.get("directions")
    if directions is not None and (
        isinstance(directions, bool) or not isinstance(directions, int) or not 1 <= directions <= beams
    ):
        problems.append(f"'scan.directions' must be a whole number from 1 to scan.beams ({beams}), got {directions!r}")
        directions = None
    base_frame = scan.get("base_frame", "base_link")
    if not isinstance(base_frame, str) or not base_frame:
        problems.append(f"'scan.base_frame' must be a frame name, got {base_frame!r}")
    gaze = _section(_section(doc, "filters", problems), "gaze", problems)
    gaze_age = _number(gaze.get("max_age_ms", 150), "filters.gaze.max_age_ms", 0.0, MAX_AGE_MS, problems)
    min_conf = _number(gaze.get("min_confidence", 0.0), "filters.gaze.min_confidence", -1e9, 1e9, problems)
    bypass = _section(doc, "bypass", problems)
    for k, v in bypass.items():
        if k not in COLUMNS or v not in COLUMNS:
            problems.append(f"'bypass.{k}' must map a column to a column (known: {list(COLUMNS)}), got {v!r}")
    remote = doc.get("remote_clock")
    remote_roles = None if remote is None else _roles(remote, "remote_clock", problems)
    demonstrator = _roles(doc.get("demonstrator_roles", ["assist_cmd"]), "demonstrator_roles", problems)
    if not demonstrator and "demonstrator_roles" in doc:
        problems.append("'demonstrator_roles' must name at least one role (default: [assist_cmd])")
    version = doc.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int):
        problems.append(f"'version' must be a whole number, got {version!r}")
    split_doc = _section(doc, "split", problems)
    try:
        split = Split(
            key=str(split_doc.get("key", "course")),
            train=_labels(split_doc.get("train", ["A", "B"]), "split.train", problems),
            test=_labels(split_doc.get("test", ["C"]), "split.test", problems),
            exclude_roles=_names(split_doc.get("exclude_roles", ["practice"]), "split.exclude_roles", problems),
            practice_laps=tuple(int(x) for x in split_doc.get("practice_laps", ())),
            train_laps=tuple(int(x) for x in split_doc.get("train_laps", ())),
            test_laps=tuple(int(x) for x in split_doc.get("test_laps", ())),
        )
    except (TypeError, ValueError, OverflowError) as err:
        problems.append(f"bad 'split': {err}")
        split = Split()
    if problems:
        raise ProtocolError("; ".join(problems), path=path, fix="see pipelines/generalisation-2019.yaml")
    return Protocol(
        name=str(doc["name"]),
        version=int(version),
        rate_hz=float(rate),
        clock=str(clock),
        topics=dict(topics),
        states=states,
        max_age_ms=tol,
        scan_beams=int(beams),
        base_frame=str(base_frame),
        features=features,
        target=target,
        bypass={str(k): str(v) for k, v in bypass.items()},
        gaze_max_age_ms=float(gaze_age or 0.0),
        gaze_min_confidence=float(min_conf or 0.0),
        split=split,
        scan_directions=directions,
        alignment=alignment,
        mappings=mappings,
        scan_mounts=mounts,
        target_derived=tuple(str(r) for r in derived),
        trials=trials,
        demonstrator_roles=demonstrator,
        remote_clock=remote_roles,
        source=str(path),
    )


def _alignment(doc: Any, problems: list[str]) -> Alignment:
    """``alignment: {delay_ms: auto | <ms>, max_ms, step_ms}``; absent means estimate the delay."""
    if doc is None:
        return Alignment()
    if not isinstance(doc, dict):
        problems.append("'alignment' must be a mapping such as {delay_ms: auto} or {delay_ms: 270}")
        return Alignment()
    unknown = sorted(set(map(str, doc)) - {"delay_ms", "max_ms", "step_ms"})
    if unknown:
        problems.append(f"unknown 'alignment' keys {unknown} (known: delay_ms, max_ms, step_ms)")
    values: dict[str, float] = {}
    for key in ("max_ms", "step_ms"):
        v = _number(doc.get(key, getattr(Alignment, key)), f"alignment.{key}", 0.0, MAX_DELAY_MS, problems,
                    low_ok=False)
        if v is not None:
            values[key] = v
    if len(values) == 2 and values["max_ms"] / values["step_ms"] > MAX_DELAY_CANDIDATES:
        problems.append(f"'alignment' asks for {values['max_ms'] / values['step_ms']:.0f} candidate delays "
                        f"(max_ms / step_ms), more than {MAX_DELAY_CANDIDATES}: take a larger step_ms")
    delay = doc.get("delay_ms", "auto")
    fixed: float | None = None
    if delay != "auto":
        if isinstance(delay, str):
            problems.append(f"'alignment.delay_ms' must be auto or a number of ms, got {delay!r}")
        else:
            fixed = _number(delay, "alignment.delay_ms", 0.0, MAX_DELAY_MS, problems)
    return Alignment(delay_ms=fixed, **values)


_START_KINDS = ("first_motion", "log_start")
_FINISH_KINDS = ("log_end",)


def _marker(doc: Any, key: str, kinds: tuple[str, ...], problems: list[str]) -> Marker:
    """``<kind>``, ``{topic: <name>}`` or (finish) ``{region: {x, y, radius}}``."""
    if isinstance(doc, str) and doc in kinds:
        return Marker(doc)
    if isinstance(doc, dict) and set(doc) == {"topic"} and isinstance(doc["topic"], str) and doc["topic"]:
        return Marker("topic", topic=doc["topic"])
    region = doc.get("region") if isinstance(doc, dict) and set(doc) == {"region"} else None
    if key == "finish" and isinstance(region, dict):
        values = [v for k in ("x", "y", "radius") if isinstance(v := region.get(k), int | float)]
        if len(values) == 3 and not any(isinstance(v, bool) for v in values) and values[2] > 0:
            return Marker("region", region=(float(values[0]), float(values[1]), float(values[2])))
    forms = [*kinds, "{topic: <name>}", *(["{region: {x: <m>, y: <m>, radius: <m>}}"] if key == "finish" else [])]
    problems.append(f"'trials.{key}' must be one of {', '.join(forms)}, got {doc!r}")
    return Marker(kinds[0])


def _flag(doc: Any, key: str, problems: list[str]) -> Flag | None:
    """A topic name, or ``{topic: <name>, value: <expression>}``; absent: not recorded."""
    from ladpipe.runtime.fields import ExpressionError, parse

    if doc is None:
        return None
    if isinstance(doc, str) and doc:
        return Flag(doc)
    if isinstance(doc, dict) and isinstance(doc.get("topic"), str) and set(doc) <= {"topic", "value"}:
        value = str(doc.get("value", "data"))
        try:
            parse(value)
        except ExpressionError as err:
            problems.append(f"'trials.{key}.value': {err}")
            return None
        return Flag(str(doc["topic"]), value)
    problems.append(f"'trials.{key}' must be a topic or {{topic: <name>, value: <expression>}}, got {doc!r}")
    return None


def _trials(doc: Any, topics: dict[str, Any], problems: list[str]) -> Trials:
    """The ``trials`` section; absent keys take :class:`Trials`' defaults."""
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        problems.append("'trials' must be a mapping (see pipelines/generalisation-2019.yaml)")
        return Trials()
    known = set(Trials.__dataclass_fields__)
    unknown = sorted(set(doc) - known)
    if unknown:
        problems.append(f"unknown 'trials' keys {unknown} (known: {', '.join(sorted(known))})")
    numbers: dict[str, Any] = {}
    for key in ("motion_m", "motion_rad", "timeout_s"):
        v = doc.get(key, getattr(Trials, key))
        if v is None and key == "timeout_s":
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or v <= 0:
            problems.append(f"'trials.{key}' must be a positive number, got {v!r}")
        else:
            numbers[key] = float(v)
    for key in ("bootstrap", "seed"):
        v = doc.get(key, getattr(Trials, key))
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if key == "bootstrap" else 0):
            problems.append(f"'trials.{key}' must be a {'positive' if key == 'bootstrap' else 'non-negative'} "
                            f"whole number, got {v!r}")
        else:
            numbers[key] = v
    command = doc.get("command")
    if command is not None and command not in ("joint_cmd", "user_cmd"):
        problems.append(f"'trials.command' must be joint_cmd or user_cmd, got {command!r}")
        command = None
    if command is not None and command not in topics:
        problems.append(f"'trials.command' names role {command!r}, which 'topics' does not give")
        command = None
    fallback = doc.get("fallback")
    if fallback is not None and not (isinstance(fallback, str) and fallback):
        problems.append(f"'trials.fallback' must be a topic name, got {fallback!r}")
        fallback = None
    return Trials(
        start=_marker(doc.get("start", "first_motion"), "start", _START_KINDS, problems),
        finish=_marker(doc.get("finish", "log_end"), "finish", _FINISH_KINDS, problems),
        safety_stop=_flag(doc.get("safety_stop"), "safety_stop", problems),
        collision=_flag(doc.get("collision"), "collision", problems),
        fallback=fallback,
        command=command,
        **numbers,
    )


#: The columns a role's mapping may set: the short name in the protocol -> the synced column.
MAPPABLE: dict[str, dict[str, str]] = {
    "user_cmd": {"lin": "user_lin", "ang": "user_ang"},
    "assist_cmd": {"lin": "assist_lin", "ang": "assist_ang"},
    "joint_cmd": {"lin": "joint_lin", "ang": "joint_ang"},
    "gaze": {"yaw": "gaze_yaw", "valid": "gaze_valid", "confidence": "gaze_confidence"},
    "help": {"value": "help"},
    "odom": {"x": "x", "y": "y", "yaw": "yaw"},
}


def _split_mappings(topics: dict[str, Any], problems: list[str]) -> tuple[dict[str, Any], dict[str, dict[str, str]]]:
    """Roles given as ``{topic: ..., <column>: <expression>}`` become a topic plus a column mapping; every
    expression is parsed here, so a bad one is reported when the protocol loads."""
    from ladpipe.runtime.fields import ExpressionError, parse

    plain: dict[str, Any] = {}
    mappings: dict[str, dict[str, str]] = {}
    for role, value in topics.items():
        if not isinstance(value, dict):
            plain[role] = value
            continue
        allowed = MAPPABLE.get(role)
        if allowed is None:
            problems.append(f"role {role!r} takes a topic name, not a field mapping")
            continue
        topic = value.get("topic")
        if not isinstance(topic, str) or not topic:
            problems.append(f"role {role!r}: a mapping needs 'topic: <name>'")
            continue
        plain[role] = topic
        columns: dict[str, str] = {}
        for key, text in value.items():
            if key == "topic":
                continue
            if key not in allowed:
                problems.append(f"role {role!r}: unknown column {key!r} (a {role} mapping sets {', '.join(allowed)})")
                continue
            try:
                parse(text)
            except ExpressionError as err:
                problems.append(f"role {role!r}, column {key!r}: {err}")
                continue
            columns[allowed[key]] = str(text)
        mappings[role] = columns
    return plain, mappings


def _mounts(doc: Any, problems: list[str]) -> dict[str, tuple[float, float, float]]:
    """``scan: mounts: {<scan topic>: {x: m, y: m, yaw: rad}}``."""
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        problems.append("'scan.mounts' must map scan topics to {x, y, yaw}")
        return {}
    out: dict[str, tuple[float, float, float]] = {}
    for topic, pose in doc.items():
        values = [pose.get(k) for k in ("x", "y", "yaw")] if isinstance(pose, dict) else []
        numbers = [n for n in map(_finite, values) if n is not None]
        if len(numbers) != 3:
            problems.append(f"'scan.mounts.{topic}' must be {{x: <m>, y: <m>, yaw: <rad>}}, got {pose!r}")
            continue
        out[str(topic)] = (numbers[0], numbers[1], numbers[2])
    return out
