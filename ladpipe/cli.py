"""The ``ladpipe`` command line: one command per stage, no logic.

Each command parses its arguments and calls one function of a stage package; heavy imports happen inside the
command so ``ladpipe --help`` and the runtime start fast. A :class:`LadpipeError` becomes one line on stderr and
exit code 1; usage errors exit 2 (typer's convention).
"""

from __future__ import annotations

import gc
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from ladpipe import __version__
from ladpipe.errors import LadpipeError

__all__ = ["app", "main"]

#: Modules of the `pipeline` extra; the wheelchair's base install has only the runtime, verify and replay.
PIPELINE_MODULES = frozenset({
    "pyarrow", "polars", "scipy", "sklearn", "torch", "optuna", "matplotlib", "dvc", "yaml", "jsonschema", "tqdm",
})

app = typer.Typer(
    name="ladpipe",
    help="Turn smart-wheelchair ROS logs into assistive policies (Learning Assistance by Demonstration).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _no_blas_threads() -> None:
    """Before numpy loads: one OpenBLAS thread, for commands that do no linear algebra.

    OpenBLAS starts a thread per core when numpy is imported, and they spin a while before they sleep:
    ``python -c "import numpy"`` costs 0.20-0.26 s CPU here, 0.11-0.13 s with one thread, and on two cores
    that spinning competes with ingest's own threads. A value the user set is kept.
    """
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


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
    plots: Annotated[bool, typer.Option(help="Write a PNG of each course with the driven path.")] = True,
    repeats: Annotated[
        int | None, typer.Option(help="Runs of each test track per condition (default 1; 3 with --policy).")
    ] = None,
    tests_only: Annotated[
        bool, typer.Option(help="Simulate only the test tracks (no practice/training).")
    ] = False,
) -> None:
    """Simulate the LAD experiment and write real ROS logs plus OUT_DIR/sessions.yaml."""
    from ladpipe.sim import simulate_experiment

    manifest = simulate_experiment(
        out_dir,
        minutes=minutes,
        seed=seed,
        fmt=fmt,
        protocol=protocol,
        policy=policy,
        noise=noise,
        plots=plots,
        repeats=repeats,
        tests_only=tests_only,
    )
    typer.echo(f"wrote {manifest}")


@app.command()
def inspect(
    log: Annotated[Path, typer.Argument(help="A .mcap, .bag, .db3 file or a ROS 2 bag folder.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List a log's topics, types, counts, first/last times and rates."""
    _no_blas_threads()
    from ladpipe.ingest import inspect_log

    info = inspect_log(log)
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    typer.echo(f"{info['path']}  ({info['format']})")
    for t in info["topics"]:
        span = (t["last_ns"] - t["first_ns"]) / 1e9 if t["count"] else 0.0
        rate = (t["count"] - 1) / span if span > 0 else 0.0
        typer.echo(f"  {t['name']:<32} {t['type']:<40} {t['count']:>9}  {rate:8.2f} Hz")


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
    replace: Annotated[
        bool, typer.Option(help="Overwrite a session folder that a different log wrote.")
    ] = False,
) -> None:
    """Ingest ROS logs into one Parquet file per (session, topic)."""
    _no_blas_threads()
    from ladpipe.ingest import ingest_inputs

    results = ingest_inputs(
        inputs, out, strict=strict, msg_dirs=msg_dir or [], progress=progress, replace=replace
    )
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
) -> None:
    """Merge scanners, invert readings and resample every stream onto the protocol's grid."""
    from ladpipe.protocol import load_protocol
    from ladpipe.sync import sync_all

    paths = sync_all(ingested, out, load_protocol(protocol))
    typer.echo(f"synced {len(paths)} sessions -> {out}")


@app.command()
def dataset(
    synced: Annotated[Path, typer.Option(help="Folder written by `ladpipe sync`.")] = Path("data/synced"),
    out: Annotated[Path, typer.Option(help="Dataset folder.")] = Path("data/dataset"),
    protocol: Annotated[
        str, typer.Option(help="Protocol name in pipelines/ or a path.")
    ] = "generalisation-2019",
    help_weight: Annotated[float, typer.Option(help="Sample weight where the driver asked for help.")] = 1.0,
    split: Annotated[
        str, typer.Option(help="course (protocol's train/test) or loco (leave one course out).")
    ] = ("course"),
) -> None:
    """Drop gaze failures, weight help samples and split by course into a learning-ready dataset."""
    from ladpipe.dataset import build_dataset
    from ladpipe.protocol import load_protocol

    path = build_dataset(synced, out, load_protocol(protocol), help_weight=help_weight, split=split)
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
) -> None:
    """Tune every reducer x model cell under an equal budget and score it per course split."""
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
    )
    typer.echo(f"sweep: {table}")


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
) -> None:
    """Refit one reducer + model on all training data and export a versioned artifact."""
    from ladpipe.artifacts import train_and_export

    path = train_and_export(
        dataset_dir, out, params_path=params, sweep_dir=sweep_dir, reducer=reducer, model=model
    )
    typer.echo(f"artifact -> {path}")


_TRUST_HELP = "Trust store: a folder of the lab's public keys (*.pub) or one key (default: $LADPIPE_TRUSTED_KEYS)."
_UNSIGNED_HELP = "Accept an unsigned artifact (the lab's own tests only; the chair requires a trusted signature)."


@app.command()
def verify(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder with manifest.json.")],
    key: Annotated[
        Path | None, typer.Option(help="Ed25519 public key (PEM); require a valid signature.")
    ] = None,
    trust: Annotated[Path | None, typer.Option(help=_TRUST_HELP)] = None,
    allow_unsigned: Annotated[bool, typer.Option(help=_UNSIGNED_HELP)] = False,
) -> None:
    """Check an artifact's manifest, every file's sha256 and its signature by a trusted key, then that its
    arrays build the policy (every op's arrays present, shapes consistent), as the chair would load it."""
    from ladpipe.runtime import AssistPolicy

    manifest = AssistPolicy.load(artifact_dir, public_key=key, trust=trust, allow_unsigned=allow_unsigned).manifest
    typer.echo(f"ok: {manifest['name']} {manifest['version']} ({len(manifest['files'])} files verified)")


@app.command()
def sign(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder with manifest.json.")],
    key: Annotated[Path, typer.Option(help="Ed25519 private key (PEM). Created with --generate.")],
    generate: Annotated[bool, typer.Option(help="Create the key pair (KEY and KEY.pub) if missing.")] = False,
) -> None:
    """Sign an artifact's manifest with the lab's ed25519 key."""
    from ladpipe.artifacts import sign_artifact

    sig = sign_artifact(artifact_dir, key, generate=generate)
    typer.echo(f"signed -> {sig}")


@app.command()
def replay(
    artifact_dir: Annotated[Path, typer.Argument(help="Artifact folder.")],
    log: Annotated[Path, typer.Argument(help="A recorded session log.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    key: Annotated[Path | None, typer.Option(help="Ed25519 public key (PEM) the artifact is signed by.")] = None,
    trust: Annotated[Path | None, typer.Option(help=_TRUST_HELP)] = None,
    allow_unsigned: Annotated[bool, typer.Option(help=_UNSIGNED_HELP)] = False,
) -> None:
    """Run a log through the artifact as the wheelchair would, at the grid rate."""
    from ladpipe.runtime.replay import replay_log

    result = replay_log(artifact_dir, log, public_key=key, trust=trust, allow_unsigned=allow_unsigned)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    for name in ("ticks", "rmse", "fallbacks", "latency_ms"):
        typer.echo(f"{name}: {result.get(name)}")


@app.command()
def report(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("reports/site"),
    params: Annotated[Path, typer.Option(help="params.yaml.")] = Path("params.yaml"),
    metrics: Annotated[
        Path | None, typer.Option(help="Where to write the report's JSON metrics (default OUT/report.json).")
    ] = None,
) -> None:
    """Write the generalisation report (Markdown, HTML, JSON) from the stage outputs."""
    from ladpipe.report import build_report

    path = build_report(out, params_path=params, metrics_path=metrics)
    typer.echo(f"report -> {path}")


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app; a LadpipeError becomes one line on stderr and exit 1 (usage errors exit 2)."""
    try:
        app(args=argv, prog_name="ladpipe")  # standalone: click prints usage errors and exits 2
    except LadpipeError as err:
        typer.echo(f"error: {err.line()}", err=True)
        sys.exit(1)
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] not in PIPELINE_MODULES:
            raise
        typer.echo(f"error: this command needs the lab's pipeline install ({err.name} is missing) "
                   "(pip install 'ladpipe[pipeline]')", err=True)
        sys.exit(1)
    finally:
        if argv is None:  # the console script: the process ends here
            # Everything still alive (numpy, pyarrow, the typer app) would be walked once more by the
            # interpreter's final collection; frozen, it is not. `ladpipe ingest` of the benchmark's 60-minute
            # MCAP: median of 6 runs 1.62 s -> 1.54 s.
            gc.freeze()


if __name__ == "__main__":
    main()
