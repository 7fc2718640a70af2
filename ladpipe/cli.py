"""The ``ladpipe`` command line: one command per stage, no logic.

Each command parses its arguments and calls one function of a stage package; heavy imports happen inside the
command so ``ladpipe --help`` and the runtime start fast. A :class:`LadpipeError` becomes one line on stderr and
exit code 1; usage errors exit 2 (typer's convention).
"""

from __future__ import annotations

import gc
import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from ladpipe import __version__
from ladpipe.blas import OPENBLAS_ONLY, pin_blas_threads
from ladpipe.errors import LadpipeError, UsageError, os_error

__all__ = ["app", "main"]

#: Modules of the `pipeline` extra; the wheelchair's base install has the runtime, the log readers (inspect,
#: replay) and verify.
PIPELINE_MODULES = frozenset({
    "polars", "scipy", "sklearn", "torch", "optuna", "matplotlib", "dvc", "jsonschema", "tqdm", "mcap",
})

app = typer.Typer(
    name="ladpipe",
    help="Turn smart-wheelchair ROS logs into assistive policies (Learning Assistance by Demonstration).",
    no_args_is_help=True,
    add_completion=True,  # `ladpipe --install-completion` (bash, zsh, fish, PowerShell)
    pretty_exceptions_enable=False,
)


def _emit(as_json: bool, doc: dict[str, Any], line: str) -> None:
    """Print a command's result: ``doc`` as JSON with ``--json``, else the one-line summary ``line``."""
    typer.echo(json.dumps(doc, indent=2, sort_keys=True, default=str) if as_json else line)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ladpipe {__version__}")
        raise typer.Exit


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """ladpipe: ingest, synchronise, learn, export and replay assistive policies."""


@app.command()
def simulate(
    out_dir: Annotated[Path, typer.Argument(help="Folder for the logs and sessions.yaml.")],
    minutes: Annotated[float, typer.Option(help="Minutes of driving per training session.")] = 10.0,
    seed: Annotated[int, typer.Option(help="Random seed; the same seed gives the same messages.")] = 0,
    fmt: Annotated[str, typer.Option("--format", help="Log format: mcap, bag or db3.")] = "mcap",
    protocol: Annotated[
        str, typer.Option(help="Experiment to simulate: generalisation-2019 or one-shot-2016.")
    ] = ("generalisation-2019"),
    policy: Annotated[
        Path | None,
        typer.Option(help="Drive the test tracks with this policy artifact instead of the demonstrator."),
    ] = None,
    noise: Annotated[
        float | None, typer.Option(help="Demonstrator noise (rad/s, std); default from the config.")
    ] = None,
    delay_swing: Annotated[
        float | None,
        typer.Option(help="The demonstrator's reaction delay wanders up to this either side of its mean (s)."),
    ] = None,
    plots: Annotated[bool, typer.Option(help="Write a PNG of each course with the driven path.")] = True,
    repeats: Annotated[
        int | None, typer.Option(help="Runs of each test track per condition (default 1; 3 with --policy).")
    ] = None,
    tests_only: Annotated[
        bool, typer.Option(help="Simulate only the test tracks (no practice/training).")
    ] = False,
    jobs: Annotated[
        int, typer.Option(help="Sessions simulated at once, one worker process each (same files for any number).")
    ] = 2,
) -> None:
    """Simulate the LAD experiment and write real ROS logs plus OUT_DIR/sessions.yaml.

    Example: ladpipe simulate data/raw --minutes 2 --seed 1 --format bag
    """
    from ladpipe.io import claim, mark_owned
    from ladpipe.sim import simulate_experiment

    claim(out_dir)  # it writes sessions.yaml and logs into OUT_DIR: never into a folder of the user's
    manifest = simulate_experiment(
        out_dir,
        minutes=minutes,
        seed=seed,
        fmt=fmt,
        protocol=protocol,
        policy=policy,
        noise=noise,
        delay_swing=delay_swing,
        plots=plots,
        repeats=repeats,
        tests_only=tests_only,
        jobs=jobs,
    )
    mark_owned(out_dir)
    typer.echo(f"wrote {manifest}")


@app.command()
def inspect(
    log: Annotated[Path, typer.Argument(help="A .mcap, .bag, .db3 file or a ROS 2 bag folder.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Show a log as `rosbag info` does: duration, start, end, size, compression; per topic count, type, rate."""
    pin_blas_threads(OPENBLAS_ONLY)  # no linear algebra: OpenBLAS's threads would only spin
    from ladpipe.ingest.info import info_text, inspect_log

    info = inspect_log(log)
    typer.echo(json.dumps(info, indent=2) if as_json else info_text(info))


@app.command()
def ingest(
    inputs: Annotated[list[Path], typer.Argument(help="Logs, ROS 2 bag folders, or a sessions.yaml.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder: OUT/<session>/<topic-key>.parquet.")],
    strict: Annotated[
        bool, typer.Option(help="Fail on a truncated log or a bad chunk instead of warning.")
    ] = False,
    msg_dir: Annotated[
        list[Path] | None,
        typer.Option("--msg-dir", help="Folder of custom .msg files (package/msg/Name.msg)."),
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    replace: Annotated[
        bool, typer.Option(help="Overwrite a session folder that a different log wrote.")
    ] = False,
    protocol: Annotated[
        str | None, typer.Option(help="Ingest only the topics this protocol reads (name in pipelines/ or a path).")
    ] = None,
    topics: Annotated[
        list[str] | None, typer.Option("--topics", help="Ingest only this topic (repeat for more).")
    ] = None,
    start: Annotated[
        str | None, typer.Option(help="First log time: seconds from the log's start, @<epoch s> or ISO 8601.")
    ] = None,
    end: Annotated[
        str | None, typer.Option(help="Last log time: seconds from the log's start, @<epoch s> or ISO 8601.")
    ] = None,
) -> None:
    """Ingest ROS logs into one Parquet file per (session, topic).

    Example: ladpipe ingest data/raw/sessions.yaml --out data/ingested --protocol generalisation-2019
    """
    pin_blas_threads(OPENBLAS_ONLY)  # no linear algebra: OpenBLAS's threads would compete with ingest's
    from ladpipe.ingest import ingest_inputs
    from ladpipe.ingest.api import selection

    chosen = selection(protocol=protocol, topics=topics, start=start, end=end)
    results = ingest_inputs(
        inputs, out, strict=strict, msg_dirs=msg_dir or [], progress=progress, replace=replace, selection=chosen
    )
    if as_json:
        _emit(True, {"sessions": [vars(r) for r in results]}, "")
        return
    for r in results:
        typer.echo(f"{r.session}: {r.messages} messages, {r.topics} topics -> {r.out_dir}")


@app.command()
def sync(
    ingested: Annotated[Path, typer.Option(help="Folder written by `ladpipe ingest`.")] = Path(
        "data/ingested"
    ),
    out: Annotated[Path, typer.Option(help="Folder for <session>.parquet on the grid.")] = Path(
        "data/synced"
    ),
    protocol: Annotated[
        str, typer.Option(help="Protocol name in pipelines/ or a path.")
    ] = "generalisation-2019",
    allow_clock_faults: Annotated[
        bool,
        typer.Option("--allow-clock-faults", help="Drop the messages a clock fault spoils (counted in "
                     "<session>.sync.json) instead of failing the session."),
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Merge scanners, invert readings, estimate the demonstrator's delay, sample every stream causally.

    Example: ladpipe sync --ingested data/ingested --out data/synced --protocol one-shot-2016
    """
    pin_blas_threads(OPENBLAS_ONLY)  # the delay estimate's small solves: faster on one thread than contended ones
    from ladpipe.protocol import load_protocol
    from ladpipe.sync import sync_all

    paths = sync_all(ingested, out, load_protocol(protocol), allow_clock_faults=allow_clock_faults)
    _emit(as_json, {"out": out, "sessions": paths}, f"synced {len(paths)} sessions -> {out}")


@app.command()
def dataset(
    synced: Annotated[Path, typer.Option(help="Folder written by `ladpipe sync`.")] = Path("data/synced"),
    out: Annotated[Path, typer.Option(help="Dataset folder.")] = Path("data/dataset"),
    protocol: Annotated[
        str, typer.Option(help="Protocol name in pipelines/ or a path.")
    ] = "generalisation-2019",
    help_weight: Annotated[float, typer.Option(help="Sample weight where the driver asked for help.")] = 1.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Drop gaze failures, weight help samples and split by the protocol's courses (or laps) into a learning-ready
    dataset. Leave-one-course-out is a score of the sweep (sweep.loco), not a split of the dataset.

    Example: ladpipe dataset --synced data/synced --out data/dataset --help-weight 2
    """
    from ladpipe.dataset import build_dataset
    from ladpipe.protocol import load_protocol

    path = build_dataset(synced, out, load_protocol(protocol), help_weight=help_weight)
    if as_json:
        from ladpipe.dataset.layout import INFO_FILE
        from ladpipe.dataset.load import read_dataset_json

        info = read_dataset_json(path / INFO_FILE)
        keys = ("rows", "rows_train", "rows_test", "dataset_hash", "feature_names", "target_names", "rate_hz")
        _emit(True, {"dataset": path, **{k: info.get(k) for k in keys}, "alignment": info.get("alignment")}, "")
        return
    typer.echo(f"dataset -> {path}")


@app.command()
def sweep(
    dataset_dir: Annotated[Path, typer.Option("--dataset", help="Dataset folder.")] = Path("data/dataset"),
    out: Annotated[Path, typer.Option(help="Folder for the sweep table and per-cell results.")] = Path(
        "reports/sweep"
    ),
    params: Annotated[Path, typer.Option(help="params.yaml with the sweep section.")] = Path("params.yaml"),
    reducers: Annotated[
        str | None, typer.Option(help="Comma-separated reducer names (default: all).")
    ] = None,
    models: Annotated[str | None, typer.Option(help="Comma-separated model names (default: all).")] = None,
    executor: Annotated[
        str | None, typer.Option(help="local (joblib) or dask (default: params cluster.executor, else local).")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786 (default: cluster.scheduler).")
    ] = None,
    jobs: Annotated[int, typer.Option(help="Cells run in parallel by the local executor.")] = 2,
    allow_failed: Annotated[
        bool, typer.Option("--allow-failed", help="Exit 0 even if cells fail (default: params sweep.allow_failed).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Tune every reducer x model cell under an equal budget and score it per course split; a failed cell
    fails the command (exit 1) unless --allow-failed.

    Example: ladpipe sweep --reducers SubSamp16,PCA90 --models Ridge,GP-SE --jobs 2
    """
    from ladpipe.io import read_json
    from ladpipe.learn import run_sweep

    table = run_sweep(
        dataset_dir,
        out,
        params_path=params,
        reducers=reducers,
        models=models,
        executor=executor,
        scheduler=scheduler,
        jobs=jobs,
        allow_failed=allow_failed,
    )
    metrics_doc = read_json(out / "metrics.json", fix="rerun `ladpipe sweep`") if as_json else {}
    _emit(as_json, {"table": table, "metrics": metrics_doc}, f"sweep: {table}")


#: ``--protocol`` of the commands after `ladpipe dataset`: the dataset knows its protocol, so the option only names
#: the file where it is not one of pipelines/, and another protocol is refused.
_BUILT_WITH_HELP = ("The protocol the dataset was built with (name in pipelines/ or a path; default: the one its "
                    "info.json names); another is refused.")


@app.command()
def train(
    dataset_dir: Annotated[Path, typer.Option("--dataset", help="Dataset folder.")] = Path("data/dataset"),
    out: Annotated[Path, typer.Option(help="Artifact folder.")] = Path("models/assist-policy"),
    params: Annotated[Path, typer.Option(help="params.yaml with the policy section.")] = Path("params.yaml"),
    sweep_dir: Annotated[Path, typer.Option(help="Sweep results, to pick the best cell.")] = Path(
        "reports/sweep"
    ),
    reducer: Annotated[
        str | None, typer.Option(help="Reducer name (default: params or the sweep's best).")
    ] = None,
    model: Annotated[
        str | None, typer.Option(help="Model name (default: params or the sweep's best).")
    ] = None,
    protocol: Annotated[str | None, typer.Option(help=_BUILT_WITH_HELP)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Refit one reducer + model on all training data and export a versioned artifact, for the protocol the
    dataset was built with.

    Example: ladpipe train --reducer PCA90 --model Ridge --out models/assist-policy
    """
    from ladpipe.artifacts import train_and_export
    from ladpipe.io import read_json

    path = train_and_export(
        dataset_dir, out, params_path=params, sweep_dir=sweep_dir, reducer=reducer, model=model, protocol=protocol
    )
    if as_json:
        manifest = read_json(path / "manifest.json", fix="rerun `ladpipe train`")
        keys = ("name", "version", "content_hash", "dataset_hash", "selection")
        _emit(True, {"artifact": path, **{k: manifest.get(k) for k in keys}}, "")
        return
    typer.echo(f"artifact -> {path}")


_TRUST_HELP = "Trust store: a folder of the lab's public keys (*.pub) or one key (default: $LADPIPE_TRUSTED_KEYS)."
_UNSIGNED_HELP = ("Accept an unsigned artifact (the lab's own tests only; the chair requires a trusted signature). "
                  "It never switches configured keys off: a signed artifact is still checked, and an unsigned one "
                  "loaded where trusted keys are configured is announced on stderr.")
_ROLLBACK_HELP = ("Accept a version older than the highest this chair accepted for the name (or another artifact "
                  "under that version); it is not recorded ($LADPIPE_STATE_DIR/accepted.json).")


export_app = typer.Typer(help="Write ladpipe data in other tools' formats.", no_args_is_help=True)
app.add_typer(export_app, name="export")


@export_app.command("lerobot")
def export_lerobot(
    dataset_dir: Annotated[Path, typer.Argument(help="Dataset folder written by `ladpipe dataset`.")],
    out: Annotated[Path, typer.Argument(help="Folder for the LeRobot v3.0 dataset (replaced whole).")],
    robot_type: Annotated[str, typer.Option(help="info.json's robot_type.")] = "smart-wheelchair",
    protocol: Annotated[str | None, typer.Option(help=_BUILT_WITH_HELP)] = None,
) -> None:
    """Write a dataset as a LeRobot v3.0 dataset: an episode per run of consecutive grid ticks of a session
    (sessions split where ticks were dropped), the course split as splits.

    Example: ladpipe export lerobot data/dataset exports/lerobot
    """
    from ladpipe.interop import export_lerobot as run_export

    done = run_export(dataset_dir, out, robot_type=robot_type, protocol=protocol)
    typer.echo(f"lerobot {done.episodes} episodes from {done.sessions} sessions, {done.frames} frames, "
               f"splits {done.splits} -> {done.root}")


@app.command()
def verify(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder with manifest.json.")],
    key: Annotated[
        Path | None, typer.Option(help="Ed25519 public key (PEM); require a valid signature.")
    ] = None,
    trust: Annotated[Path | None, typer.Option(help=_TRUST_HELP)] = None,
    allow_unsigned: Annotated[bool, typer.Option(help=_UNSIGNED_HELP)] = False,
    allow_rollback: Annotated[bool, typer.Option(help=_ROLLBACK_HELP)] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Check an artifact's manifest, every file's sha256 and its signature by a trusted key, then that its
    arrays build the policy (every op's arrays present, shapes consistent), as the chair would load it.

    Example: ladpipe verify assist-policy --key lab.key.pub
    """
    from ladpipe.runtime import AssistPolicy

    policy = AssistPolicy.load(
        artifact_dir, public_key=key, trust=trust, allow_unsigned=allow_unsigned, allow_rollback=allow_rollback
    )
    manifest = policy.manifest
    doc = {"ok": True, "name": manifest["name"], "version": manifest["version"], "files": len(manifest["files"]),
           "content_hash": manifest.get("content_hash"), "signature_checked": policy.signed_by is not None}
    _emit(as_json, doc, f"ok: {manifest['name']} {manifest['version']} ({len(manifest['files'])} files verified)")


@app.command()
def keygen(
    key: Annotated[Path, typer.Argument(help="Where to write the private key (PEM, mode 0600), outside the "
                                             "repository; the public key goes to KEY.pub.")],
) -> None:
    """Create the lab's ed25519 signing key pair: KEY and KEY.pub. Touches no artifact; never replaces a key.

    Example: ladpipe keygen ~/.config/ladpipe/lab.key
    """
    from ladpipe.artifacts import generate_keypair

    pub = generate_keypair(key)
    typer.echo(f"key -> {key} (keep it private), public key -> {pub} (for the chair's trust store)")


@app.command()
def sign(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder with manifest.json.")],
    key: Annotated[Path, typer.Option(help="Ed25519 private key (PEM). Created with `ladpipe keygen KEY`.")],
    generate: Annotated[bool, typer.Option(hidden=True, help="Removed: use `ladpipe keygen KEY`.")] = False,
) -> None:
    """Sign an artifact's manifest with the lab's ed25519 key. For the DVC-tracked policy use `ladpipe release`,
    which signs it and records the signed bytes in dvc.lock (signed here, its stage is left out of date).

    Example: ladpipe sign exports/assist-policy --key ~/.config/ladpipe/lab.key
    """
    from ladpipe.artifacts import sign_artifact

    if generate:
        raise UsageError("--generate was removed: it created a key and signed the artifact in place in one step",
                         path=key, fix="create the key with `ladpipe keygen KEY`; release the DVC-tracked "
                                       "policy with `ladpipe release`, which signs it")
    sig = sign_artifact(artifact_dir, key)
    typer.echo(f"signed -> {sig}")


@app.command()
def release(
    artifact_dir: Annotated[Path, typer.Argument(help="The policy artifact (a DVC output).")] = Path(
        "models/assist-policy"
    ),
    key: Annotated[
        Path | None,
        typer.Option(help="Ed25519 private key outside the repository (default: $LADPIPE_SIGNING_KEY, then "
                          "params release.key)."),
    ] = None,
    params: Annotated[Path, typer.Option(help="params.yaml with the release section.")] = Path("params.yaml"),
    push: Annotated[bool, typer.Option(help="dvc push the signed artifact to the default remote.")] = True,
    git_remote: Annotated[
        str | None, typer.Option(help="Also push the release commit and its tag to this git remote.")
    ] = None,
) -> None:
    """Sign the policy, record the signed bytes in dvc.lock, commit and tag NAME@vX.Y.Z, and push.

    Example: ladpipe release --key ~/.config/ladpipe/lab.key --git-remote origin
    """
    from ladpipe.artifacts.release import release as run_release
    from ladpipe.artifacts.release import resolve_key

    repo = Path.cwd()
    done = run_release(repo, artifact_dir, resolve_key(repo, key, params), push=push, git_remote=git_remote)
    typer.echo(f"released {done.tag} at {done.commit[:12]} (signature {done.signature}; "
               f"{'pushed' if done.pushed else 'not pushed: run dvc push'})")


@app.command()
def replay(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder.")],
    log: Annotated[Path, typer.Argument(help="A recorded session log.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    key: Annotated[Path | None, typer.Option(help="Ed25519 public key (PEM) the artifact is signed by.")] = None,
    trust: Annotated[Path | None, typer.Option(help=_TRUST_HELP)] = None,
    allow_unsigned: Annotated[bool, typer.Option(help=_UNSIGNED_HELP)] = False,
    demonstrator: Annotated[
        str | None,
        typer.Option(help="Whose reactions the log holds (their training delay scores the replay); default: the "
                     "log's entry in a sessions.yaml beside it, else the one delay training used."),
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Write every tick to this Parquet file.")] = None,
    mcap: Annotated[
        Path | None, typer.Option("--mcap", help="Write the log plus the policy's output to this MCAP file.")
    ] = None,
    allow_rollback: Annotated[bool, typer.Option(help=_ROLLBACK_HELP)] = False,
) -> None:
    """Run a log through the artifact as the wheelchair would, at the grid rate.

    The RMSE compares the chair's command at each tick with the demonstrator's in reaction to that tick's inputs
    (at the tick plus the demonstrator's training delay), as the sweep scores; rmse_same_tick with the command at
    the tick itself.

    Example: ladpipe replay models/assist-policy data/raw/test-C-track1-help.mcap --out ticks.parquet --mcap a.mcap
    """
    from ladpipe.replay import replay_log

    if demonstrator is None:
        demonstrator = _demonstrator_of(log)
    result = replay_log(artifact_dir, log, public_key=key, trust=trust, allow_unsigned=allow_unsigned,
                        allow_rollback=allow_rollback, demonstrator=demonstrator, ticks_out=out, mcap_out=mcap)
    for mount in result["mounts"].values():
        if "warning" in mount:
            typer.echo(f"warning: {log}: {mount['warning']}", err=True)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    for name in ("ticks", "reference", "rmse", "rmse_same_tick", "fallbacks", "latency_ms", "mounts"):
        typer.echo(f"{name}: {result.get(name)}")


def _demonstrator_of(log: Path) -> str | None:
    """The demonstrator a sessions.yaml beside ``log`` names for it (``None`` without one)."""
    manifest = log.parent / "sessions.yaml"
    if not manifest.is_file():
        return None
    from ladpipe.sessions import read_sessions

    for sess in read_sessions(manifest):
        if sess.log.resolve() == log.resolve():
            return sess.demonstrator
    return None


@app.command()
def report(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("reports/site"),
    params: Annotated[Path, typer.Option(help="params.yaml.")] = Path("params.yaml"),
    metrics: Annotated[
        Path | None, typer.Option(help="Where to write the report's JSON metrics (default OUT/report.json).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Write the generalisation report (Markdown, HTML, JSON) from the stage outputs.

    Example: ladpipe report --out reports/site --metrics reports/report.json
    """
    from ladpipe.io import read_json
    from ladpipe.report import build_report

    path = build_report(out, params_path=params, metrics_path=metrics)
    metrics_file = metrics or out / "report.json"
    doc = {"report": path, "metrics": read_json(metrics_file, fix="rerun `ladpipe report`") if as_json else {}}
    _emit(as_json, doc, f"report -> {path}")


@app.command()
def trials(
    manifests: Annotated[list[Path], typer.Argument(help="sessions.yaml files; the sessions with a condition.")],
    protocol: Annotated[str, typer.Option(help="Protocol name or YAML path.")] = "generalisation-2019",
    as_json: Annotated[bool, typer.Option("--json", help="Print every trial's figures and the rows as JSON.")] = False,
) -> None:
    """Table II from recorded trials: completion time, path, clearance, safety events, help, fallbacks and
    jerk per trial, and per track and condition with the improvement over no help.

    Example: ladpipe trials data/closed_loop/sessions.yaml --protocol generalisation-2019 --json
    """
    from ladpipe.protocol import load_protocol
    from ladpipe.trials import trials_table

    table = trials_table(manifests, load_protocol(protocol))
    if as_json:
        typer.echo(json.dumps(table.to_dict(), indent=2, sort_keys=True))
        return
    for r in table.rows:
        mean, imp = r["completion_s_mean"], r["improvement"]
        typer.echo(
            f"{r['track']} {r['condition']}: {r['finished']} of {r['n']} finished, "
            + ("–" if mean is None else f"{mean:.1f} s")
            + ("" if imp is None else f", improvement {100 * imp:+.1f} % "
               f"[{100 * r['improvement_low']:+.1f}, {100 * r['improvement_high']:+.1f}]")
        )


_METAVARS = {"path": "PATH", "float": "FLOAT", "int": "INT", "str": "TEXT"}


def _plain_metavars(command: Any) -> Any:
    """Help shows ``--out PATH`` and ``INPUTS...``, not typer's ``<path>``, ``<list[Path]>`` or ``{inputs}``,
    and nothing after an on/off flag (typer prints ``<bool>``). ``command`` is typer's click command tree."""
    ctx = command.context_class(command, info_name="ladpipe")
    for param in [*command.params, *filter(None, [command.get_help_option(ctx)])]:
        if getattr(param, "is_flag", False):
            param.metavar = ""
        elif param.metavar is None and hasattr(param, "display_type"):
            label = str(param.display_type(ctx)).strip("<>")
            many = label.startswith("list[")
            label = label.removeprefix("list[").removesuffix("]")
            plain = _METAVARS.get(label.lower(), label.upper()) + ("..." if many else "")
            if param.param_type_name == "argument":  # the name column says INPUTS, the type column PATH...
                param.metavar = (param.name or "").upper()
                param.display_type_rich = lambda ctx, text=plain: text
            else:
                param.metavar = plain
    for sub in getattr(command, "commands", {}).values():
        _plain_metavars(sub)
    return command


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app; a LadpipeError becomes one line on stderr and exit 1 (usage errors exit 2)."""
    try:
        # standalone: click prints usage errors and exits 2
        _plain_metavars(typer.main.get_command(app))(args=argv, prog_name="ladpipe")
    except LadpipeError as err:
        typer.echo(f"error: {err.line()}", err=True)
        sys.exit(1)
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] not in PIPELINE_MODULES:
            raise
        typer.echo(f"error: this command needs the lab's pipeline install ({err.name} is missing) "
                   "(pip install 'ladpipe[pipeline]')", err=True)
        sys.exit(1)
    except OSError as err:  # a full disk, a file that went away: what the system said, one line
        typer.echo(f"error: {os_error(err).line()}", err=True)
        sys.exit(1)
    finally:
        if argv is None:  # the console script: the process ends here
            # Everything still alive (numpy, pyarrow, the typer app) would be walked once more by the
            # interpreter's final collection; frozen, it is not (benchmarks/results/startup.md).
            gc.freeze()


if __name__ == "__main__":
    main()
