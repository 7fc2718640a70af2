"""Forged and hostile artifacts: every field edit is caught, forgeries with recomputed hashes are refused in
one line, and ``predict`` turns any observation into a command and a reason without raising."""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import os
import stat
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ladpipe.artifacts.signing import generate_keypair, sign_artifact
from ladpipe.cli import main
from ladpipe.errors import LadpipeError, VerificationError
from ladpipe.runtime import AssistPolicy, Command, Gaze, Observation, Scan, verify_artifact
from ladpipe.runtime.format import content_hash

T = 1_700_000_000_000_000_000


def _leaves(doc: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """The path of every scalar in a JSON document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _leaves(v, (*path, i))
    else:
        yield path


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


def _changed(value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        return value * 10 + 1
    if isinstance(value, str):
        return value + "x"
    return 0


def _write(root: Path, manifest: dict[str, Any], *, rehash: bool) -> None:
    if rehash:
        manifest["content_hash"] = content_hash(manifest)
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2))


def test_every_field_edit_without_a_new_hash_is_refused(policy_dir: Path, tally: Counter[str]) -> None:
    """Issue 18: protocol topics and rate_hz lay outside the hash; now no field does."""
    original = json.loads((policy_dir / "manifest.json").read_text())
    paths = [p for p in _leaves(original) if p[0] not in ("content_hash", "files")]
    assert ("protocol", "rate_hz") in paths and any(p[:2] == ("protocol", "topics") for p in paths)
    for path in paths:
        forged = copy.deepcopy(original)
        value = forged
        for key in path:
            value = value[key]
        _set(forged, path, _changed(value))
        _write(policy_dir, forged, rehash=False)
        tally["cases tried"] += 1
        with pytest.raises(VerificationError):
            verify_artifact(policy_dir, allow_unsigned=True)
        tally["clean errors"] += 1


FORGERIES: dict[str, Callable[[dict[str, Any]], None]] = {
    "no features": lambda m: m.pop("features"),
    "no target": lambda m: m.pop("target"),
    "no limits": lambda m: m.pop("limits"),
    "no pipeline": lambda m: m.pop("pipeline"),
    "string rate": lambda m: m["protocol"].__setitem__("rate_hz", "4"),
    "string limit": lambda m: m["limits"].__setitem__(next(iter(m["limits"])), ["-1", "1"]),
    "one limit": lambda m: m["limits"].__setitem__(next(iter(m["limits"])), [0.5]),
    "no target names": lambda m: m["target"].__setitem__("names", []),
    "names not a list": lambda m: m["target"].__setitem__("names", "assist_ang"),
    "spec missing": lambda m: m["features"].pop("spec"),
    "beams a string": lambda m: m["features"]["spec"].__setitem__("beams", "360"),
    "scanner without beams": lambda m: m["features"]["scanners"][0].pop("n_beams"),
    "max age negative": lambda m: m["sampling"]["streams"][0].__setitem__("max_age_ns", -1),
    "max age in ms": lambda m: m["sampling"]["streams"][0].__setitem__("max_age_ns", 150.0),
    "gaze rule missing": lambda m: m["sampling"].__setitem__("gaze", None),
    "unknown op": lambda m: m["pipeline"]["heads"][0].__setitem__("op", "pickle"),
    "head without file": lambda m: m["pipeline"]["heads"][0].pop("file"),
    "file not listed": lambda m: m["pipeline"]["heads"][0].__setitem__("file", "nothere.npz"),
    "no heads": lambda m: m["pipeline"].__setitem__("heads", []),
    "outputs a string": lambda m: m["pipeline"].__setitem__("n_outputs", "1"),
    "outputs wrong": lambda m: m["pipeline"].__setitem__("n_outputs", 7),
    "features wrong": lambda m: m["pipeline"].__setitem__("n_features_in", 3),
    "unexpected field": lambda m: m.__setitem__("eval", "__import__('os')"),
    "format version 2": lambda m: m.__setitem__("format_version", 2),
    "version true": lambda m: m.__setitem__("format_version", True),
    "features a list": lambda m: m.__setitem__("features", []),
}


@pytest.mark.parametrize("name", sorted(FORGERIES))
def test_forgery_with_recomputed_hash_is_one_clean_error(
    policy_dir: Path, name: str, tally: Counter[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 18: these passed verify and made load raise KeyError / ValueError / AttributeError."""
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    FORGERIES[name](manifest)
    _write(policy_dir, manifest, rehash=True)
    tally["cases tried"] += 1
    with pytest.raises(VerificationError):
        AssistPolicy.load(policy_dir, allow_unsigned=True)
    with pytest.raises(SystemExit) as exc:
        main(
            ["verify", str(policy_dir), "--allow-unsigned"]
            if name != "file not listed"
            else ["replay", str(policy_dir), "x.mcap", "--allow-unsigned"]
        )
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and err.startswith("error: ") and len(err.splitlines()) == 1, err
    tally["clean errors"] += 1


@pytest.mark.parametrize("drop", ["all", "one"])
def test_op_file_without_its_arrays_is_refused(policy_dir: Path, drop: str, tally: Counter[str]) -> None:
    """Issue 18: a standardize .npz without arrays was silently the identity."""
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    ops = manifest["pipeline"]["steps"] + manifest["pipeline"]["heads"]
    for op in ops:
        target = policy_dir / op["file"]
        with np.load(target) as npz:
            arrays = {k: npz[k] for k in npz.files}
        saved = target.read_bytes()
        kept = {} if drop == "all" else dict(list(arrays.items())[1:])
        buf = io.BytesIO()
        np.savez(buf, **kept)
        target.write_bytes(buf.getvalue())
        forged = copy.deepcopy(manifest)
        for f in forged["files"]:
            if f["path"] == op["file"]:
                f.update(sha256=hashlib.sha256(buf.getvalue()).hexdigest(), size=len(buf.getvalue()))
        _write(policy_dir, forged, rehash=True)
        tally["cases tried"] += 1
        with pytest.raises(VerificationError, match=r"missing|malformed"):
            AssistPolicy.load(policy_dir, allow_unsigned=True)
        tally["clean errors"] += 1
        target.write_bytes(saved)


@pytest.mark.parametrize(
    "text",
    ["[" * 100_000 + "]" * 100_000, '{"format": NaN}', '{"a": Infinity}', '{"a": 1, "a": 2}', "\xff"],
    ids=["deep", "nan", "infinity", "repeated-key", "not-utf8"],
)
def test_hostile_manifest_json_is_one_line(
    policy_dir: Path, text: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    (policy_dir / "manifest.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["verify", str(policy_dir), "--allow-unsigned"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert "Traceback" not in err and len(err) < 400
    tally["clean errors"] += 1


def test_generated_private_key_is_owner_only(policy_dir: Path, tmp_path: Path) -> None:
    """Issue 18: atomic_path's chmod made the generated private key 0644."""
    key = tmp_path / "keys" / "lab.key"
    generate_keypair(key)
    sign_artifact(policy_dir, key)
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    mask = os.umask(0)
    os.umask(mask)
    public = stat.S_IMODE(key.with_name("lab.key.pub").stat().st_mode)
    assert public == 0o666 & ~mask  # an ordinary file's mode: a test with & alone would pass 0o777 too
    assert public & 0o044  # the public key is readable


_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([None, "1.0", True, (), [1.0], np.float32(0.5), np.nan, -np.inf]),
)
_times = st.one_of(
    st.none(),
    st.floats(allow_nan=True),
    st.integers(min_value=T - 10**10, max_value=T + 10**9),
    st.sampled_from(["now", np.int64(T), np.float64(T)]),
)


def _ranges(n: int) -> st.SearchStrategy[Any]:
    beam = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -1.0, 2.5]))
    return st.one_of(
        st.lists(beam, min_size=n, max_size=n).map(np.asarray),
        st.sampled_from([np.full(n, np.nan), np.full(n, -np.inf), np.full(n, np.inf), np.zeros(n), -np.ones(n)]),
        st.sampled_from([None, "ranges", np.ones(3), np.ones((n, 2)), [None] * n, np.array(["a"] * n)]),
    )


def _plausible(n: int) -> st.SearchStrategy[Any]:
    """``n`` ranges around a distance, a few beams NaN, +-Inf, zero or negative (small to generate)."""
    odd = st.lists(st.tuples(st.integers(0, n - 1), st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -1.0])), max_size=8)

    def build(base: float, slope: float, spots: list[tuple[int, float]]) -> Any:
        r = base + slope * np.sin(np.linspace(0, 6, n))
        for i, v in spots:
            r[i] = v
        return r

    return st.builds(build, st.floats(0.5, 10.0), st.floats(0.0, 0.4), odd)


def _observations(sizes: list[int]) -> st.SearchStrategy[Any]:
    """Hostile observations for scanners of ``sizes`` beams, and plausible ones (so both paths run)."""
    n_scans, n_beams = len(sizes), sizes[0]
    scan = st.one_of(
        st.none(),
        st.builds(Scan, _ranges(n_beams), _times),
        st.sampled_from(["scan", 3, (1, 2)]),
    )
    scans = st.one_of(
        st.lists(scan, min_size=n_scans, max_size=n_scans),
        st.lists(scan, max_size=n_scans + 1),
        st.sampled_from([None, "scans", 5]),
    )
    gaze = st.one_of(
        st.none(), st.builds(Gaze, _numbers, st.one_of(st.booleans(), _numbers), _numbers, _times), st.just((0.1,))
    )
    user = st.one_of(
        st.none(), st.builds(Command, _numbers, _numbers, _times), st.sampled_from([(0.3, 0.1), "go", 1.0])
    )
    extra = st.one_of(st.just({}), st.dictionaries(st.text(max_size=8), _numbers, max_size=3), st.just(None))
    obs = st.builds(Observation, scans, gaze, user, _times, extra)
    good_scans = st.tuples(*(st.builds(Scan, _plausible(n), st.just(T)) for n in sizes)).map(list)
    good = st.builds(
        Observation,
        good_scans,
        st.builds(Gaze, st.floats(-4, 4), st.just(True), st.floats(0.5, 1.0), st.just(T)),
        st.builds(Command, st.floats(-3, 3), st.floats(-3, 3), st.just(T)),
        st.just(T),
    )
    return st.one_of(good, obs, st.sampled_from([None, "obs", 42, {"scans": []}]))


def test_predict_never_raises_and_stays_within_limits(built_policy: Path, tally: Counter[str]) -> None:
    """For any observation: a command and a reason, never an exception, targets never outside the limits."""
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    limits = {t: (float(lo), float(hi)) for t, lo, hi in zip(policy.targets, policy.lo, policy.hi, strict=True)}

    @settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(_observations([s.n_beams for s in policy.scanners]))
    def check(obs: Any) -> None:
        tally["cases tried"] += 1
        try:
            pred = policy.predict(obs)
        except Exception:
            tally["tracebacks"] += 1
            raise
        assert math.isfinite(pred.linear) and math.isfinite(pred.angular)
        assert pred.assisted or (isinstance(pred.fallback, str) and pred.fallback)
        for target, value in pred.targets.items():
            lo, hi = limits[target]
            assert lo <= value <= hi
        tally["fallbacks" if pred.fallback is not None else "assisted"] += 1

    check()


def test_loading_any_forgery_raises_only_ladpipe_errors(policy_dir: Path, tally: Counter[str]) -> None:
    """Random JSON put in each top-level field (hash recomputed): load refuses it or loads, never crashes."""
    original = json.loads((policy_dir / "manifest.json").read_text())
    junk = st.recursive(
        st.none()
        | st.booleans()
        | st.integers()
        | st.floats(allow_nan=False, allow_infinity=False)
        | st.text(max_size=5),
        lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
        max_leaves=8,
    )

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(st.sampled_from(sorted(original)), junk)
    def check(field: str, value: Any) -> None:
        forged = copy.deepcopy(original)
        forged[field] = value
        _write(policy_dir, forged, rehash=True)
        tally["cases tried"] += 1
        try:
            AssistPolicy.load(policy_dir, allow_unsigned=True)
        except LadpipeError:
            tally["clean errors"] += 1

    check()


def test_the_chair_requires_a_trusted_signature(
    policy_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 18: signatures were optional, so whoever could write the folder decided what drives the chair."""
    monkeypatch.delenv("LADPIPE_TRUSTED_KEYS", raising=False)
    for argv in (["verify", str(policy_dir)], ["replay", str(policy_dir), str(tmp_path / "any.mcap")]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 1 and "no trusted key" in err and len(err.splitlines()) == 1
    with pytest.raises(VerificationError, match="no trusted key"):
        AssistPolicy.load(policy_dir)
    store = tmp_path / "trusted"
    store.mkdir()
    generate_keypair(tmp_path / "lab.key")
    sign_artifact(policy_dir, tmp_path / "lab.key")
    with pytest.raises(VerificationError, match="no public key"):
        AssistPolicy.load(policy_dir, trust=store)
    generate_keypair(tmp_path / "other.key")
    sign_artifact(policy_dir, tmp_path / "other.key")  # re-signed by a key not in the store
    (store / "lab.key.pub").write_bytes((tmp_path / "lab.key.pub").read_bytes())
    with pytest.raises(VerificationError, match="bad signature"):
        AssistPolicy.load(policy_dir, trust=store)
    sign_artifact(policy_dir, tmp_path / "lab.key")
    assert AssistPolicy.load(policy_dir, trust=store).name == "assist-policy"
    monkeypatch.setenv("LADPIPE_TRUSTED_KEYS", str(store))
    assert AssistPolicy.load(policy_dir).name == "assist-policy"
    with pytest.raises(SystemExit) as exc:
        main(["verify", str(policy_dir)])
    assert exc.value.code == 0
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    manifest["protocol"]["rate_hz"] = 40  # forged, hashes recomputed: only the signature can tell
    _write(policy_dir, manifest, rehash=True)
    with pytest.raises(VerificationError, match="bad signature"):
        AssistPolicy.load(policy_dir)
