"""``AssistPolicy``: load a verified artifact and turn raw observations into a safe assistance command.

Safety rules: the artifact is verified before any array is parsed, and the arrays are parsed from the very
bytes that were hashed; a version older than the chair accepted is refused (:mod:`ladpipe.runtime.accepted`);
every input is checked (present, finite,
fresh, the right shape, gaze trusted) and any failure passes the driver's command through with the reason; so
does an input where the model is extrapolating (a GP's std above the manifest's ``uncertainty.max_std_share``
of its prior std: the training data explain too little there); the policy's outputs are clamped to the
manifest's limits. Without a usable driver command the chair is told to
stop.
"""

from __future__ import annotations

import io
import math
import numbers
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import VerificationError
from ladpipe.runtime.accepted import accept
from ladpipe.runtime.features import FeatureSpec, ScannerGeometry, feature_vector, invert, merge_scans
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan
from ladpipe.runtime.ops import Program, build_program
from ladpipe.runtime.sampling import GAZE_REASONS, SamplingPlan, fresh
from ladpipe.runtime.verify import VerifiedArtifact, read_artifact, signature_keys

__all__ = ["AssistPolicy", "load_arrays"]

_NUMERIC_KINDS = "biuf"
#: Command component each target drives; anything else is reported but not sent.
_COMPONENT = {"assist_lin": "linear", "assist_ang": "angular"}


def load_arrays(data: bytes, path: Path) -> dict[str, npt.NDArray[Any]]:
    """Every array of a verified ``.npz`` held in ``data`` (the bytes that were hashed, never the file read
    again), refusing object arrays (``allow_pickle=False``); ``path`` names the file in messages."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise VerificationError(
            f"cannot load arrays: {err}", path=path, fix="re-export the artifact with `ladpipe train`"
        ) from err
    for key, a in arrays.items():
        if a.dtype.kind not in _NUMERIC_KINDS:
            raise VerificationError(
                f"array {key!r} has dtype {a.dtype}, only numbers are allowed",
                path=path,
                fix="re-export the artifact with `ladpipe train`",
            )
    return arrays


def geometry_from_dict(doc: Mapping[str, Any]) -> ScannerGeometry:
    """A :class:`ScannerGeometry` from a manifest's scanner entry."""
    f = {name: float(doc[name]) for name in ("angle_min", "angle_increment", "range_min", "range_max",
                                             "mount_x", "mount_y", "mount_yaw")}
    return ScannerGeometry(n_beams=int(doc["n_beams"]), **f)


class AssistPolicy:
    """A loaded, verified policy. Build it with :meth:`load`."""

    def __init__(self, manifest: dict[str, Any], program: Program, path: Path) -> None:
        self.manifest = manifest
        self.program = program
        self.path = path
        #: The trusted key the artifact's signature held under (``None``: loaded unsigned).
        self.signed_by: Path | None = None
        feats = manifest["features"]
        self.spec = FeatureSpec.from_dict(feats["spec"])
        self.scanners = [geometry_from_dict(s) for s in feats.get("scanners", [])]
        if self.spec.scan and not self.scanners:
            raise VerificationError(
                "the feature spec needs a scan but the manifest lists no scanners",
                path=path,
                fix="re-export the artifact with `ladpipe train`",
            )
        try:
            self.plan = SamplingPlan.from_dict(manifest["sampling"])
        except (KeyError, TypeError, ValueError) as err:
            raise VerificationError(
                f"the manifest's sampling plan is malformed: {err!r}",
                path=path,
                fix="re-export the artifact with `ladpipe train`",
            ) from err
        #: Each stream role's maximum age, from the plan the protocol compiled to (what sync sampled by).
        self.max_age_ns = {st.role: st.max_age_ns for st in self.plan.streams}
        self.gaze_rule = self.plan.gaze
        if "gaze_yaw" in self.spec.scalars and self.gaze_rule is None:
            raise VerificationError(
                "the feature spec uses gaze_yaw but the sampling plan has no gaze rule",
                path=path,
                fix="re-export the artifact with `ladpipe train`",
            )
        self.targets: list[str] = list(manifest["target"]["names"])
        self.bypass: dict[str, str] = dict(manifest["target"].get("bypass", {}))
        limits = manifest.get("limits", {})
        self.lo = np.array([float(limits.get(t, [-math.inf, math.inf])[0]) for t in self.targets])
        self.hi = np.array([float(limits.get(t, [-math.inf, math.inf])[1]) for t in self.targets])
        self.with_std = True
        #: Fall back where a head's std exceeds this share of its prior std (``None``: never; a manifest from
        #: before the limit existed has none).
        share = (manifest.get("uncertainty") or {}).get("max_std_share")
        self.max_std_share: float | None = None if share is None else float(share)
        self.std_limit = (
            np.full(len(self.targets), np.inf) if share is None else float(share) * program.prior_std()
        )

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        public_key: str | Path | None = None,
        trust: str | Path | None = None,
        allow_unsigned: bool = False,
        allow_rollback: bool = False,
        with_std: bool = True,
    ) -> AssistPolicy:
        """Verify ``path`` (hashes, format, paths, and a signature by ``public_key`` or a trusted key unless
        ``allow_unsigned``, see :func:`ladpipe.runtime.verify_artifact`), then load it from the bytes that were
        verified. Under a trusted signature, a version older than the highest accepted for its name (or
        another artifact under that version) is refused unless ``allow_rollback``, and a higher one is
        recorded (:mod:`ladpipe.runtime.accepted`). ``with_std=False`` skips the std, and with it the
        uncertainty fallback."""
        root = Path(path)
        keys = signature_keys(root, public_key, trust=trust, allow_unsigned=allow_unsigned)
        verified = read_artifact(root, keys)
        policy = cls.from_verified(verified, root, with_std=with_std)
        if verified.signed_by is not None:  # only a trusted signature vouches for the name and version
            accept(verified.manifest, root, allow_rollback=allow_rollback)
        return policy

    @classmethod
    def from_verified(cls, verified: VerifiedArtifact, path: Path, *, with_std: bool = True) -> AssistPolicy:
        """The policy in ``verified`` (:func:`ladpipe.runtime.verify.read_artifact`), its arrays parsed from the
        bytes that were hashed; ``path`` is the folder it came from. No signature or version is checked here:
        :meth:`load` is the chair's door; this one is for a folder its own process has just written."""
        manifest = verified.manifest
        arrays = {name: load_arrays(data, path / name) for name, data in verified.files.items()}
        try:
            program = build_program(manifest["pipeline"], arrays)
        except (KeyError, TypeError, ValueError) as err:
            raise VerificationError(
                f"the manifest's pipeline is malformed: {err!r}",
                path=path,
                fix="re-export the artifact with `ladpipe train`",
            ) from err
        policy = cls(manifest, program, path)
        policy.with_std = with_std
        policy.signed_by = verified.signed_by
        return policy

    @property
    def name(self) -> str:
        return str(self.manifest["name"])

    @property
    def version(self) -> str:
        return str(self.manifest["version"])

    def predict_features(
        self, X: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
        """Raw outputs ``(n, k)`` (unclamped) and std for feature rows ``(n, d)`` in the manifest's order (the
        std :meth:`predict` decides with: an upper bound where that decides, see
        :class:`ladpipe.runtime.ops.GaussianProcess`)."""
        X2 = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return self.program.run(X2, with_std=self.with_std, max_std_share=self.max_std_share)

    def uncertain(self, std: npt.NDArray[np.float64]) -> str | None:
        """The fallback reason where a std row ``(k,)`` exceeds its limit, else ``None``."""
        over = np.flatnonzero(std > self.std_limit)  # NaN (a head without std) never exceeds
        if not over.size:
            return None
        i = int(over[0])
        return (
            f"model uncertain: {self.targets[i]} std {std[i]:.3g} > {self.std_limit[i]:.3g} "
            f"({self.max_std_share:g} of its prior std)"
        )

    def features(self, obs: Observation) -> npt.NDArray[np.float64] | str:
        """The feature vector for ``obs``, or the reason it cannot be built."""
        inverted = None
        if self.spec.scan:
            scan_or_reason = self._scan(obs)
            if isinstance(scan_or_reason, str):
                return scan_or_reason
            inverted = scan_or_reason
        scalars: dict[str, float] = {}
        for name in self.spec.scalars:
            value = self._scalar(name, obs)
            if isinstance(value, str):
                return value
            scalars[name] = value
        x = feature_vector(inverted, scalars, self.spec)
        if not np.all(np.isfinite(x)):
            return "a feature is not finite"
        return x

    def predict(self, obs: Observation) -> Prediction:
        """The assistance command for one tick (see the module's safety rules).

        Never raises, whatever ``obs`` holds: anything unusable falls back with its reason (the driver's
        command passed through, or a stop without a usable driver command or clock), and the targets
        always lie within the manifest's limits.
        """
        if not isinstance(obs, Observation):
            return Prediction(0.0, 0.0, {}, None, f"no observation ({type(obs).__name__}): stop")
        user = obs.user
        lin, ang = (_number(user.linear), _number(user.angular)) if isinstance(user, Command) else (None, None)
        if user is None or lin is None or ang is None:
            return Prediction(0.0, 0.0, {}, None, "driver command missing or not finite: stop")
        if self.max_age_ns and _ns(obs.t_ns) is None:
            return Prediction(0.0, 0.0, {}, None, f"no valid clock (t_ns={_shown(obs.t_ns)}) to age the inputs: stop")
        if self._stale(obs, "user_cmd", user.stamp_ns):
            return Prediction(0.0, 0.0, {}, None, "driver command stale: stop")
        user = Command(lin, ang, user.stamp_ns)
        try:
            return self._assist(obs, user)
        except (TypeError, ValueError, AttributeError, IndexError, KeyError, OverflowError) as err:
            return self._passthrough(user, f"observation not usable ({type(err).__name__}: {err})"[:200])

    def _assist(self, obs: Observation, user: Command) -> Prediction:
        x = self.features(obs)
        if isinstance(x, str):
            return self._passthrough(user, x)
        mean, std = self.predict_features(x[None, :])
        out = mean[0]
        if not np.all(np.isfinite(out)):
            return self._passthrough(user, "the model's output is not finite")
        stds = (
            None
            if std is None
            else {t: float(s) for t, s in zip(self.targets, std[0], strict=True) if math.isfinite(float(s))}
        )
        model = {t: float(v) for t, v in zip(self.targets, out, strict=True)}
        if std is not None and (reason := self.uncertain(std[0])) is not None:
            return self._passthrough(user, reason, stds or None, model)
        clipped = np.clip(out, self.lo, self.hi)
        targets = {t: float(v) for t, v in zip(self.targets, clipped, strict=True)}
        command = {"linear": user.linear, "angular": user.angular}
        for target, value in targets.items():
            if target in _COMPONENT:
                command[_COMPONENT[target]] = value
        return Prediction(
            command["linear"],
            command["angular"],
            targets,
            stds or None,
            None,
            clamped=bool(np.any(clipped != out)),
            model=model,
        )

    def _passthrough(self, user: Command, reason: str, std: dict[str, float] | None = None,
                     model: dict[str, float] | None = None) -> Prediction:
        return Prediction(user.linear, user.angular, {}, std, reason, model=model)

    def _stale(self, obs: Observation, role: str, stamp_ns: int | None) -> bool:
        """Not usable by the sampling rule training used (``ladpipe.runtime.sampling.fresh``: older than the
        role's maximum age, or from after now); a stamp that is not a time counts as stale (an input without a
        stamp is not aged). :meth:`predict` has already refused an observation without a valid clock."""
        limit = self.max_age_ns.get(role)
        if limit is None or stamp_ns is None:
            return False
        now, then = _ns(obs.t_ns), _ns(stamp_ns)
        if now is None or then is None:
            return True
        return not fresh(now, then, limit)

    def _scan(self, obs: Observation) -> npt.NDArray[np.float32] | str:  # noqa: PLR0911  one reason per check
        if not isinstance(obs.scans, list | tuple):
            return f"scans must be a list, not {type(obs.scans).__name__}"
        if len(obs.scans) != len(self.scanners):
            return f"{len(obs.scans)} scans given, the policy needs {len(self.scanners)}"
        ranges: list[npt.NDArray[np.float64]] = []
        geoms: list[ScannerGeometry] = []
        for i, (scan, default) in enumerate(zip(obs.scans, self.scanners, strict=True)):
            if scan is None:
                return f"scan {i} missing"
            if not isinstance(scan, Scan):
                return f"scan {i} is a {type(scan).__name__}, not a Scan"
            if self._stale(obs, "scans", scan.stamp_ns):
                return f"scan {i} stale"
            geom = scan.geometry if isinstance(scan.geometry, ScannerGeometry) else default
            r = np.asarray(scan.ranges)
            if r.dtype.kind not in "iuf":
                return f"scan {i} ranges are {r.dtype}, not numbers"
            r = r.astype(np.float64)
            if r.shape != (geom.n_beams,):
                return f"scan {i} has shape {r.shape}, expected ({geom.n_beams},)"
            if not np.any(np.isinf(r) | (np.isfinite(r) & (r >= geom.range_min) & (r <= geom.range_max))):
                return f"scan {i} has no valid beam"
            ranges.append(r)
            geoms.append(geom)
        return invert(merge_scans(ranges, geoms, beams=self.spec.beams))

    def _scalar(self, name: str, obs: Observation) -> float | str:
        if name == "gaze_yaw":
            return self.gaze(obs)
        if name in ("user_lin", "user_ang"):
            assert obs.user is not None
            return float(obs.user.linear if name == "user_lin" else obs.user.angular)
        value = _number(obs.extra.get(name)) if isinstance(obs.extra, Mapping) else None
        if value is None:
            return f"feature {name} missing"
        return value

    def gaze(self, obs: Observation) -> float | str:
        """The gaze yaw, or why the plan's gaze rule (``ladpipe.runtime.sampling.GazeRule``, the rule the
        dataset's filter drops by) refuses it."""
        rule = self.gaze_rule
        assert rule is not None  # __init__ refuses a gaze feature without a rule
        gaze = obs.gaze
        if gaze is None:
            return "gaze missing"
        if not isinstance(gaze, Gaze):
            return "gaze not valid"
        yaw = _number(gaze.yaw)
        yaw = math.nan if yaw is None else yaw
        conf = gaze.confidence
        number = _number(conf)
        confidence = math.inf if conf is None else (math.nan if number is None else number)
        now, stamp = _ns(obs.t_ns), _ns(gaze.stamp_ns)
        if gaze.stamp_ns is None:
            age = None
        elif now is not None and stamp is not None:
            age = [now - stamp]
        else:
            age = [-1]  # a stamp that is not a time is never fresh
        code = int(rule.reasons([yaw], [gaze.valid is True], [confidence], age)[0])
        if code == 0:
            return yaw
        reason = GAZE_REASONS[code - 1]
        if reason == "gaze_low_confidence":
            return f"gaze confidence {confidence:.2f} below {rule.min_confidence:.2f}"
        return {"gaze_missing": "gaze missing", "gaze_invalid": "gaze not valid", "gaze_stale": "gaze stale"}[reason]


def _number(value: object) -> float | None:
    """``value`` as a finite float, or None: not a real number (a bool, a string, an array), not finite, too
    large for a float, or an object whose conversion fails."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return None
    try:
        out = float(value)
    except Exception:  # any object may come in: its own __float__ may raise anything
        return None
    return out if math.isfinite(out) else None


def _ns(value: object) -> int | None:
    """A clock reading in integer nanoseconds (numpy integers too; not NaN, a float, a bool or None)."""
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        return None
    try:
        return int(value)
    except Exception:  # any object may come in: its own __int__ may raise anything
        return None


def _shown(value: object) -> str:
    """``repr(value)``, cut short, or its type where even that fails."""
    try:
        text = repr(value)
    except Exception:  # any object may come in
        return f"<{type(value).__name__}>"
    return text if len(text) <= 40 else text[:37] + "..."
