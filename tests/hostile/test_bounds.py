"""Hostile manifests and protocols: bounded work and one line each.

A ``sessions.yaml`` or protocol that would cost unbounded time or memory (a billion laughs, a file of tens of
MB, a grid at 1 MHz, a million candidate delays, deep nesting) or holds values of the wrong kind (a weekday as
the day, a date or bytes in an extra key, NaN as a rate) is refused before any work: one line naming the file
and the problem, exit 1, no output written, in well under a second.
"""

from __future__ import annotations

import copy
import random
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from ladpipe.cli import main
from ladpipe.protocol import PIPELINES_DIR

GOOD = "- {id: good, log: good.mcap, course: A, day: 1, driver: d1, demonstrator: m1, role: train}\n"
ENTRY = "{id: s2, log: s2.mcap, course: B, day: 2, driver: d1, demonstrator: m1, role: train"
LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{k}: &{k} [{', '.join(['*' + p] * 10)}]\n" for p, k in zip("abcdefgh", "bcdefghi", strict=True)
)


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str]) -> str:
    """Run ``ladpipe ARGV``: it must exit 1 with one line on stderr, quickly; that line."""
    tally["cases tried"] += 1
    started = time.perf_counter()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    seconds = time.perf_counter() - started
    err = capsys.readouterr().err.strip()
    tally["tracebacks"] += "Traceback" in err
    assert exc.value.code == 1, err
    assert err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert seconds < 5, f"{seconds:.1f} s to refuse"
    tally["clean errors"] += 1
    return err


def _manifest(old: str = "", new: str = "", tail: str = "", head: str = "") -> bytes:
    """A manifest of a good session and a second one with ``old`` replaced by ``new`` and ``tail`` appended."""
    return f"{head}sessions:\n{GOOD}- {ENTRY.replace(old, new)}{tail}}}\n".encode()


SESSION_CASES: dict[str, tuple[bytes, str]] = {
    "weekday as day": (_manifest("day: 2", "day: Monday"), "'day' must be a whole number"),
    "date as day": (_manifest("day: 2", "day: 2024-05-01"), "datetime.date(2024, 5, 1)"),
    "date in an extra key": (_manifest(tail=", recorded: 2024-05-01"), "'recorded' is a date"),
    "nan in an extra key": (_manifest(tail=", sim: {noise: .nan}"), "'sim' is nan"),
    "binary in an extra key": (_manifest(tail=", blob: !!binary aGVsbG8="), "'blob' is a bytes"),
    "list as id": (_manifest("id: s2", "id: [a, b]"), "'id' must be a name"),
    "mapping as id": (_manifest("id: s2", "id: {a: 1}"), "'id' must be a name"),
    "250-character id": (_manifest("id: s2", "id: " + "x" * 250), "250 characters"),
    "path as id": (_manifest("id: s2", "id: ../up"), "not one plain name"),
    "NUL in id": (_manifest("id: s2", 'id: "a\\0b"'), "not one plain name"),
    "list as role": (_manifest("role: train", "role: [train]"), "role ['train']"),
    "non-UTF-8 bytes": (_manifest(tail=", note: x").replace(b"note: x", b"note: \xff\xfe"), "is not UTF-8"),
    "deep nesting": (_manifest(tail=f", deep: {'[' * 500}{']' * 500}"), "nested deeper than"),
    "billion laughs": (_manifest(tail=", sim: *i", head=LAUGHS), "aliases expand it past"),
    "bad syntax": (_manifest(tail=", ]"), "does not parse as YAML"),
    "day of 400 digits": (_manifest("day: 2", "day: " + "9" * 400), "'day' must be a whole number below 2**31"),
    "extra of 400 digits": (_manifest(tail=", seed: " + "9" * 400), "'seed' is a whole number too large"),
}


@pytest.mark.parametrize("case", list(SESSION_CASES))
def test_hostile_sessions_manifest_is_one_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    body, expected = SESSION_CASES[case]
    manifest = tmp_path / "sessions.yaml"
    manifest.write_bytes(body)
    err = _cli(["ingest", str(manifest), "--out", str(tmp_path / "out"), "--no-progress"], capsys, tally)
    assert err.startswith(f"error: {manifest}: ") and expected in err, err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_a_huge_sessions_manifest_is_refused_unread(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    manifest = tmp_path / "sessions.yaml"
    with manifest.open("w") as fh:
        fh.write("sessions:\n")
        for i in range(400_000):  # about 40 MB
            fh.write(f"- {ENTRY.replace('id: s2', f'id: s{i}')}}}\n")
    err = _cli(["ingest", str(manifest), "--out", str(tmp_path / "out"), "--no-progress"], capsys, tally)
    assert "bytes, more than the" in err
    assert not (tmp_path / "out").exists()


def _protocol_doc() -> dict[str, Any]:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    assert isinstance(doc, dict)
    return doc


def _set(doc: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        doc = doc.setdefault(key, {})
    doc[last] = value


PROTOCOL_CASES: dict[str, tuple[str, Any, str]] = {
    "rate nan": ("rate_hz", float("nan"), "'rate_hz' must be a number"),
    "rate inf": ("rate_hz", float("inf"), "'rate_hz' must be a number"),
    "rate 1e6": ("rate_hz", 1e6, "at most 100"),
    "rate zero": ("rate_hz", 0, "more than 0"),
    "rate text": ("rate_hz", "fast", "'rate_hz' must be a number"),
    "rate of 400 digits": ("rate_hz", 10**400, "'rate_hz' must be a number"),
    "mount of 400 digits": ("scan.mounts", {"/scan_back": {"x": 10**400, "y": 0.0, "yaw": 3.14}}, "scan.mounts"),
    "max age nan": ("max_age_ms.scans", float("nan"), "'max_age_ms.scans' must be"),
    "max age inf": ("max_age_ms.gaze", float("inf"), "'max_age_ms.gaze' must be"),
    "delay nan": ("alignment.delay_ms", float("nan"), "'alignment.delay_ms' must be"),
    "delay inf": ("alignment.delay_ms", float("inf"), "'alignment.delay_ms' must be"),
    "delay text": ("alignment.delay_ms", "soon", "'alignment.delay_ms' must be auto or a number"),
    "max_ms 1e9": ("alignment.max_ms", 1e9, "'alignment.max_ms' must be"),
    "step_ms 1e-6": ("alignment.step_ms", 1e-6, "candidate delays"),
    "beams zero": ("scan.beams", 0, "'scan.beams' must be a whole number"),
    "beams many": ("scan.beams", "many", "'scan.beams' must be a whole number"),
    "beams a million": ("scan.beams", 1_000_000, "'scan.beams' must be a whole number"),
    "directions many": ("scan.directions", "many", "'scan.directions'"),
    "scan as list": ("scan", [360, "base_link"], "'scan' must be a mapping"),
    "filters as list": ("filters", ["gaze"], "'filters' must be a mapping"),
    "gaze filter as list": ("filters.gaze", [150], "'gaze' must be a mapping"),
    "split as list": ("split", ["A", "B"], "'split' must be a mapping"),
    "max_age as list": ("max_age_ms", [100], "'max_age_ms' must be a mapping"),
    "bypass as list": ("bypass", ["user_lin"], "'bypass' must be a mapping"),
    "gaze max age text": ("filters.gaze.max_age_ms", "old", "'filters.gaze.max_age_ms' must be"),
    "min confidence nan": ("filters.gaze.min_confidence", float("nan"), "'filters.gaze.min_confidence'"),
    "nan mount": ("scan.mounts", {"/scan_back": {"x": float("nan"), "y": 0.0, "yaw": 3.14}}, "scan.mounts./scan_back"),
    "version text": ("version", "two", "'version' must be a whole number"),
    "features as number": ("features", 3, "'features' must be a list of names"),
    "states as mapping": ("states", {"help": 1}, "'states' must be a list of names"),
    "300-character topic": ("topics.gaze", "/" + "g" * 299, "at most 200 printable characters"),
    "NUL in a topic": ("topics.user_cmd", "/user\0cmd", "at most 200 printable characters"),
    "topic as list": ("topics.gaze", ["/gaze"], "a topic must be a name"),
    "scans as number": ("topics.scans", 7, "'topics.scans' must list LaserScan topics"),
    "deep parentheses": ("topics.user_cmd", {"topic": "/joy", "lin": "(" * 250 + "axes[1]" + ")" * 250},
                         "role 'user_cmd', column 'lin'"),
    "long sum": ("topics.user_cmd", {"topic": "/joy", "lin": "+".join(["x"] * 150)}, "more than 200 tokens"),
    "many signs": ("topics.user_cmd", {"topic": "/joy", "lin": "-" * 100 + "axes[1]"}, "nested deeper than 32"),
    "remote clock as number": ("remote_clock", 5, "'remote_clock' must be a list of names"),
    "remote clock unknown role": ("remote_clock", ["assist"], "'remote_clock' names unknown role 'assist'"),
    "bypass to a number": ("bypass", {"assist_lin": 5}, "'bypass.assist_lin' must map a column to a column"),
    "huge index": ("topics.user_cmd", {"topic": "/joy", "lin": "axes[" + "9" * 30 + "]"}, "below 10**9"),
    "long expression": ("topics.user_cmd", {"topic": "/joy", "lin": "axes[1]" + " " * 5000}, "characters, more than"),
}


@pytest.mark.parametrize("case", list(PROTOCOL_CASES))
def test_hostile_protocol_is_one_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    key, value, expected = PROTOCOL_CASES[case]
    doc = _protocol_doc()
    _set(doc, key, value)
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "synced"
    err = _cli(["sync", "--ingested", str(tmp_path / "ing"), "--out", str(out), "--protocol", str(path)],
               capsys, tally)
    assert err.startswith(f"error: {path}: ") and expected in err, err
    assert not out.exists()


def test_billion_laughs_protocol_is_refused_while_composed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    path = tmp_path / "lab.yaml"
    path.write_text(LAUGHS + (PIPELINES_DIR / "generalisation-2019.yaml").read_text() + "extra: *i\n")
    err = _cli(["sync", "--ingested", str(tmp_path), "--out", str(tmp_path / "o"), "--protocol", str(path)],
               capsys, tally)
    assert "aliases expand it past" in err


def test_the_shipped_protocols_and_a_lab_manifest_still_load(tmp_path: Path) -> None:
    """The bounds leave every protocol of the project and an ordinary manifest alone."""
    from ladpipe.protocol import load_protocol
    from ladpipe.sessions import read_sessions

    for path in sorted(PIPELINES_DIR.glob("*.yaml")):
        load_protocol(path)
    manifest = tmp_path / "sessions.yaml"
    manifest.write_text("sessions:\n" + GOOD + f"- {ENTRY}, track: 1, lap: 2, sim: {{noise_std: 0.1, laps: [1, 2]}}}}\n"
                        + "- {id: s3, log: s3.mcap, course: 3, day: '4', driver: d, demonstrator: null, role: test}\n")
    good, s2, s3 = read_sessions(manifest)
    assert (good.day, s2.track, s2.lap, s2.extra) == (1, "1", 2, {"sim": {"noise_std": 0.1, "laps": [1, 2]}})
    assert (s3.course, s3.day, s3.demonstrator) == ("3", 4, "none")


HOSTILE_VALUES: list[Any] = [None, True, 0, -1, 1e308, float("nan"), float("inf"), "x", "", [], {}, [1, "a"],
                             {"a": 1}, 10**30, [[]], {"topic": 1}, "axes[", 3.5, "../x", "x" * 300, {1: 2}]


def _paths(doc: Any, pre: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path in ``doc`` (mapping keys and list indices)."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    return [p for k, v in items for p in ((*pre, k), *_paths(v, (*pre, k)))]


def _mutated(base: Any, paths: list[tuple[Any, ...]], rng: random.Random) -> Any:
    doc = copy.deepcopy(base)
    for _ in range(rng.randint(1, 3)):
        *parents, last = rng.choice(paths)
        cur = doc
        try:
            for k in parents:
                cur = cur[k]
            cur[last] = rng.choice(HOSTILE_VALUES)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation replaced a parent
    return doc


def _load_each_mutation(base: Any, paths: list[tuple[Any, ...]], path: Path, *, load: Callable[[Path], Any],
                        error: type[Exception], tally: Counter[str]) -> None:
    """Write 300 seeded mutations of ``base`` to ``path`` in turn: each loads, or is refused with one ``error``
    line (anything else raised fails the test)."""
    rng = random.Random(28)
    for _ in range(300):
        path.write_text(yaml.safe_dump(_mutated(base, paths, rng)))
        tally["cases tried"] += 1
        try:
            load(path)
        except error as err:
            assert "\n" not in str(err), str(err)
            tally["clean errors"] += 1


def test_every_mutation_of_a_protocol_loads_or_is_one_line(tmp_path: Path, tally: Counter[str]) -> None:
    """Up to three fields of the shipped protocol (and fields it leaves to defaults) set to hostile values:
    the protocol loads, or is refused with one :class:`ProtocolError` line; nothing else is raised."""
    from ladpipe.errors import ProtocolError
    from ladpipe.protocol import load_protocol

    base = _protocol_doc()
    paths = [*_paths(base), ("scan", "directions"), ("alignment", "max_ms"), ("split", "practice_laps"),
             ("remote_clock",), ("target_derived",), ("topics", "user_cmd"), ("filters", "gaze", "min_confidence")]
    _load_each_mutation(base, paths, tmp_path / "lab.yaml", load=load_protocol, error=ProtocolError, tally=tally)


def test_every_mutation_of_a_session_entry_loads_or_is_one_line(tmp_path: Path, tally: Counter[str]) -> None:
    from ladpipe.errors import DataError
    from ladpipe.sessions import read_sessions

    base = {"sessions": [{"id": "a", "log": "a.mcap", "course": "A", "day": 1, "driver": "d", "demonstrator": "m",
                          "role": "train", "track": "1", "lap": 2, "sim": {"x": [1, 2]}, "note": "n"}]}
    paths = _paths(base)
    _load_each_mutation(base, paths, tmp_path / "sessions.yaml", load=read_sessions, error=DataError, tally=tally)
