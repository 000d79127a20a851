"""MLflow tracking: where runs are stored, what each run records, and a Lightning callback for per-epoch metrics.

Store. ``--tracking-uri`` wins, then ``MLFLOW_TRACKING_URI``, then a local SQLite store in the runs folder:
``sqlite:///<cwd>/runs/mlflow.db`` with artifacts under ``runs/mlartifacts`` (``mlflow ui
--backend-store-uri sqlite:///runs/mlflow.db`` opens it). A SQLite URI given explicitly keeps its artifacts
beside its database file; any other URI (a tracking server) keeps the server's artifact location.

Every run of ``forscene-bench run`` holds (experiment ``forscene-bench``):

* params: the resolved :class:`benchmark.train.config.RunConfig`, flattened (``model_kwargs.hidden`` ...);
* tags: ``dataset.checksum``, ``dataset.format_version``, ``dataset.path``, ``package.version``,
  ``git.commit`` (``None`` outside a git checkout), ``seed``, ``hardware`` (+ ``hardware.*`` details),
  ``forscene.model``, ``forscene.profile``, ``forscene.run_dir`` (where its lock file ``run.lock`` says whether
  a RUNNING run is alive, ``benchmark.liveness``; one found dead is FAILED with ``forscene.ended``);
* metrics: ``train/loss`` and ``lr`` per epoch, ``val/*`` after each validation, ``test/*`` (every key of
  :func:`benchmark.eval.metrics.evaluate`) and ``baseline/*`` (the most-frequent-sequence baseline) at the end;
* artifacts: ``config.yaml``, ``checkpoints/best.ckpt``, ``predictions/test_predictions.parquet``,
  ``figures/fig5a_knear.png``, ``figures/fig5b_edit.png``, ``figures/fig6_samples.png``,
  ``metrics/test_metrics.json``.
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import subprocess
from pathlib import Path

import pytorch_lightning as pl

from benchmark.data.format import dataset_key
from benchmark.errors import UserError
from benchmark.files.atomic import check_output_folder

EXPERIMENT = "forscene-bench"
DEFAULT_RUNS_DIR = "runs"
RESUMABLE = ("RUNNING", "FAILED", "KILLED")  # statuses of runs that did not finish
NAME_MAX = 250  # characters of a run name or a tag key (MLflow's MAX_ENTITY_KEY_LENGTH)
TAG_VALUE_MAX = 8000  # characters of a tag value (MLflow's MAX_TAG_VAL_LENGTH)
CUT_MARK = " [cut]"


def default_tracking_uri(runs_dir: str | os.PathLike = DEFAULT_RUNS_DIR) -> str:
    return "sqlite:///" + str((Path(runs_dir) / "mlflow.db").resolve())


def resolve_tracking_uri(uri: str | None = None, runs_dir: str | os.PathLike = DEFAULT_RUNS_DIR) -> str:
    """``uri`` if given, else ``$MLFLOW_TRACKING_URI``, else the runs folder's SQLite store."""
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri(runs_dir)


DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")  # MLflow SQLAlchemy stores (a "+driver" suffix allowed)
SERVER_SCHEMES = ("http", "https")


DRIVERS = {"postgresql": ("psycopg", "postgres"), "postgresql+psycopg": ("psycopg", "postgres"),
           "postgresql+psycopg2": ("psycopg2", None), "mysql": ("MySQLdb", None), "mysql+pymysql": ("pymysql", None)}


def _check_driver(uri: str, scheme: str) -> None:
    """UserError naming the URI and the package when the database driver its scheme needs is not installed."""
    import importlib.util

    module, extra = DRIVERS.get(scheme, (None, None))
    if module is not None and importlib.util.find_spec(module) is None:
        how = (f"pip install -c constraints.txt -e '.[{extra}]'" if extra else f"install the Python package of "
               f"{module!r}")
        raise UserError(f"tracking URI {uri.split('@')[-1] if '@' in uri else uri!r}: its database driver "
                        f"{module!r} is not installed; {how}")


DB_PORTS = {"postgresql": 5432, "mysql": 3306, "mssql": 1433}


def _shown(uri: str) -> str:
    """``uri`` without its user and password."""
    if "@" not in uri or "://" not in uri:
        return uri
    scheme, rest = uri.split("://", 1)
    return f"{scheme}://{rest.split('@', 1)[1]}"


def _check_mlflow_server(uri: str, timeout: float) -> None:
    """UserError unless the server at ``uri`` answers MLflow's health check (``GET /health``: 200) in time: a
    web server that is not an MLflow tracking server answers 404 there."""
    import urllib.error
    import urllib.request

    url = uri.rstrip("/") + "/health"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            status = response.status
    except urllib.error.HTTPError as e:
        status = e.code
    except (OSError, ValueError) as e:  # a refused or timed-out request, a malformed URL
        raise UserError(f"tracking URI {uri!r}: GET {url} failed ({getattr(e, 'reason', None) or e}); is it an "
                        "MLflow tracking server (`mlflow server`)?") from None
    if status != 200:
        raise UserError(f"tracking URI {uri!r}: the server answers but is not an MLflow tracking server "
                        f"(GET {url}: HTTP {status}); pass the URL `mlflow server` prints")


def check_tracking_uri(uri: str, runs_dir: str | os.PathLike = DEFAULT_RUNS_DIR, timeout: float = 5.0) -> None:
    """Before any run, folder or download: a UserError naming the tracking URI if MLflow cannot use it.

    * the scheme is one MLflow stores runs in: ``sqlite`` (and the other SQLAlchemy databases), ``file`` or a
      plain folder, ``http(s)``, ``databricks``;
    * a SQLite database or file store lies in a folder that is (or can be made) writable; so does ``runs_dir``;
    * a tracking server answers a TCP connection and MLflow's health check within ``timeout`` seconds (MLflow
      itself retries for minutes); a database server answers a TCP connection in that time;
    Nothing is created: folders are probed with a temporary file that is removed (``files.atomic``)."""
    import socket
    from urllib.parse import urlparse

    check_output_folder(runs_dir, "--runs-dir")
    parsed = urlparse(uri)
    scheme = parsed.scheme.lower()
    if len(scheme) == 1:  # a Windows drive letter: a plain path
        scheme = ""
    if scheme == "sqlite":
        if not uri.startswith("sqlite:///") or uri == "sqlite:///":
            raise UserError(f"tracking URI {uri!r}: a SQLite store is sqlite:///PATH/TO/mlflow.db")
        db = Path(uri[len("sqlite:///"):])
        if db.is_dir():
            raise UserError(f"tracking URI {uri!r}: {db} is a folder, not a database file")
        check_output_folder(db.parent, f"tracking URI {uri!r}: folder")
    elif scheme.split("+", 1)[0] in DB_SCHEMES or scheme == "databricks":
        _check_driver(uri, scheme)
        if parsed.hostname and scheme != "databricks":  # a database server over TCP (not a local socket)
            port = parsed.port or DB_PORTS.get(scheme.split("+", 1)[0])
            try:
                socket.create_connection((parsed.hostname, port), timeout=timeout).close()
            except OSError as e:
                raise UserError(f"tracking URI {_shown(uri)!r}: no database server answers at {parsed.hostname}:"
                                f"{port} ({e.strerror or e}); start it or pass another --tracking-uri") from None
    elif scheme in ("", "file"):
        check_output_folder(Path(parsed.path if scheme else uri), f"tracking URI {uri!r}: folder")
    elif scheme in SERVER_SCHEMES:
        host, port = parsed.hostname, parsed.port or (443 if scheme == "https" else 80)
        if not host:
            raise UserError(f"tracking URI {uri!r}: no host name")
        try:
            socket.create_connection((host, port), timeout=timeout).close()
        except OSError as e:
            raise UserError(f"tracking URI {uri!r}: no tracking server answers at {host}:{port} "
                            f"({e.strerror or e}); start it or pass another --tracking-uri") from None
        _check_mlflow_server(uri, timeout)
    else:
        raise UserError(f"tracking URI {uri!r}: unknown scheme {parsed.scheme!r}; use sqlite:///PATH/mlflow.db, "
                        "a folder, http(s)://HOST:PORT or databricks")


def _artifact_root(uri: str) -> str | None:
    """Artifacts of a local SQLite store live beside the database; a server decides for itself."""
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///"):])
        return (db.parent.resolve() / "mlartifacts").as_uri()
    return None


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, or None (not a git repo, or no commit yet)."""
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else None


def hardware() -> dict[str, str]:
    """A one-line description plus details of the machine a run used."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"hardware.cpu": cpu, "hardware.cpu_count": str(os.cpu_count()),
            "hardware.torch_threads": str(torch.get_num_threads()), "hardware.platform": platform.platform()}
    if torch.cuda.is_available():
        info["hardware.gpu"] = torch.cuda.get_device_name(0)
        info["hardware"] = f"GPU {info['hardware.gpu']}"
    else:
        info["hardware"] = f"CPU {cpu} x{os.cpu_count()} (torch threads {torch.get_num_threads()})"
    return info


@contextlib.contextmanager
def store_lock(uri: str):
    """An exclusive lock (``fcntl.flock`` on ``<database>.lock``) around the first use of a local SQLite store:
    MLflow creates and migrates a new database on first contact, and two processes doing it at once fail
    ("duplicate column name"). A PostgreSQL store fails the same way ("duplicate key ... alembic_version"): there
    the lock is a PostgreSQL advisory lock held by one connection to the database. Other stores (tracking
    servers, other databases): no-op."""
    if urlparse_scheme(uri).split("+", 1)[0] == "postgresql":
        with _postgres_lock(uri):
            yield
        return
    if not uri.startswith("sqlite:///") or os.name != "posix":
        yield
        return
    import fcntl

    lock = Path(uri[len("sqlite:///"):] + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


PG_SCHEMA_LOCK = 0x466F725363656E65  # the advisory lock key ("ForScene") of MLflow's first use of a database


def urlparse_scheme(uri: str) -> str:
    from urllib.parse import urlparse

    return urlparse(uri).scheme.lower()


@contextlib.contextmanager
def _postgres_lock(uri: str):
    """``pg_advisory_lock`` on the store's database for the duration (released with the connection)."""
    import sqlalchemy
    from sqlalchemy.pool import NullPool

    engine = sqlalchemy.create_engine(uri, poolclass=NullPool)
    try:
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), {"key": PG_SCHEMA_LOCK})
            try:
                yield
            finally:
                conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:key)"), {"key": PG_SCHEMA_LOCK})
    finally:
        engine.dispose()


def check_run_labels(run_name: str | None, tags: dict[str, str]) -> None:
    """UserError unless the run name and every tag key are one line of at most NAME_MAX characters and every tag
    value is at most TAG_VALUE_MAX characters (what MLflow accepts: past it, MLflow fails once the run exists)."""
    def one_line(text: str, what: str) -> None:
        if len(text) > NAME_MAX or "\n" in text or "\r" in text:
            raise UserError(f"{what} {text[:80]!r}{'...' if len(text) > 80 else ''}: must be one line of at most "
                            f"{NAME_MAX} characters")

    if run_name is not None:
        one_line(run_name, "MLflow run name")
    for key, value in tags.items():
        one_line(key, "MLflow tag")
        if len(value) > TAG_VALUE_MAX:
            raise UserError(f"MLflow tag {key!r}: its value has {len(value):,} characters, more than MLflow's "
                            f"{TAG_VALUE_MAX:,}")


def _bounded(value: str) -> str:
    """A tag value set on a live run (an error text, a path): cut to TAG_VALUE_MAX rather than fail the run."""
    return value if len(value) <= TAG_VALUE_MAX else value[:TAG_VALUE_MAX - len(CUT_MARK)] + CUT_MARK


class Tracker:
    """One MLflow run, driven through ``MlflowClient`` (no global mlflow state: tests and runs can coexist)."""

    def __init__(self, uri: str, experiment: str = EXPERIMENT):
        from mlflow.tracking import MlflowClient

        self.uri = uri
        with store_lock(uri):  # the first use creates and migrates the schema and the experiment: one at a time
            self.client = MlflowClient(tracking_uri=uri)
            exp = self.client.get_experiment_by_name(experiment)
            if exp is None:
                self.experiment_id = self.client.create_experiment(experiment, artifact_location=_artifact_root(uri))
            else:
                self.experiment_id = exp.experiment_id
        self.run_id: str | None = None

    # -- runs
    def start(self, run_name: str | None = None, tags: dict | None = None) -> str:
        """A new RUNNING run; its name and tags are checked first (:func:`check_run_labels`), so a refused one
        creates no run."""
        tags = {k: str(v) for k, v in (tags or {}).items()}
        check_run_labels(run_name, tags)
        run = self.client.create_run(self.experiment_id, run_name=run_name, tags=tags)
        self.run_id = run.info.run_id
        return self.run_id

    def reopen(self, run_id: str) -> str:
        self.client.update_run(run_id, status="RUNNING")
        self.run_id = run_id
        return run_id

    def end(self, status: str = "FINISHED") -> None:
        if self.run_id is not None:
            self.client.set_terminated(self.run_id, status=status)

    def find_resumable(self, tags: dict[str, str]) -> list:
        """Unfinished runs whose tags equal ``tags``, newest first."""
        query = " and ".join(f"tags.`{k}` = '{v}'" for k, v in tags.items())
        runs = self.client.search_runs([self.experiment_id], filter_string=query, order_by=["attributes.start_time DESC"],
                                       max_results=50)
        return [r for r in runs if r.info.status in RESUMABLE]

    def get_run(self, run_id: str):
        return self.client.get_run(run_id)

    # -- logging
    def log_params(self, params: dict) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)) for k, v in params.items()]
        for i in range(0, len(items), 100):
            self.client.log_batch(self.run_id, params=items[i:i + 100])

    def set_tags(self, tags: dict) -> None:
        from mlflow.entities import RunTag

        self.client.log_batch(self.run_id, tags=[RunTag(k, _bounded(str(v))) for k, v in tags.items()])

    def log_metrics(self, metrics: dict, step: int | None = None) -> None:
        """Numbers only (ints, floats; NaN kept as NaN); everything else is skipped."""
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, int(step or 0)) for k, v in metrics.items()
                 if isinstance(v, (int, float)) and not isinstance(v, bool)]
        for i in range(0, len(items), 500):
            self.client.log_batch(self.run_id, metrics=items[i:i + 500])

    def log_artifact(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Log a file of the run folder as an artifact. Where the artifact store is a local folder (the default
        SQLite store's ``mlartifacts/``) the artifact is a hard link to the run folder's file, so its bytes are
        stored once (a checkpoint is not copied); elsewhere (a server, another file system) MLflow copies it."""
        dest = self._local_artifact_dir(artifact_path)
        if dest is not None:
            target = dest / Path(path).name
            try:
                dest.mkdir(parents=True, exist_ok=True)
                if target.exists() or target.is_symlink():
                    target.unlink()
                os.link(path, target)
                return
            except OSError:  # another device, a file system without hard links: copy
                pass
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def _local_artifact_dir(self, artifact_path: str | None) -> Path | None:
        """The local folder of this run's artifacts under ``artifact_path``, or None for a remote store."""
        from urllib.parse import unquote, urlparse

        if getattr(self, "_artifact_uri", (None, None))[0] != self.run_id:  # one look-up per run, not per file
            self._artifact_uri = (self.run_id, self.client.get_run(self.run_id).info.artifact_uri)
        parsed = urlparse(self._artifact_uri[1])
        if parsed.scheme not in ("", "file") or (parsed.netloc not in ("", "localhost")):
            return None
        root = Path(unquote(parsed.path))
        return root / artifact_path if artifact_path else root

    def log_dataset(self, manifest: dict, path, splits: dict[str, int]) -> None:
        """The dataset as the run's input (MLflow's Dataset column): named by its source, its digest the dataset
        ID (content, ``benchmark.data.format.dataset_key``), each split's push count a tag (``pushes.train``, ...;
        MLflow keeps one input per dataset and run)."""
        import warnings

        from mlflow.data.dataset_source_registry import resolve_dataset_source
        from mlflow.data.meta_dataset import MetaDataset
        from mlflow.entities import DatasetInput, InputTag

        with warnings.catch_warnings():  # "can be interpreted in multiple ways": a local folder, either way
            warnings.simplefilter("ignore", UserWarning)
            source = resolve_dataset_source(str(Path(path).resolve()))
        dataset = MetaDataset(source,
                              name=f"forscene-{manifest.get('source', 'dataset')}", digest=dataset_key(manifest)[:12])
        tags = [InputTag("mlflow.data.context", "train"), *(InputTag(f"pushes.{k}", str(n)) for k, n in splits.items())]
        entry = [DatasetInput(dataset._to_mlflow_entity(), tags=tags)]
        try:
            self.client.log_inputs(self.run_id, datasets=entry)
        except Exception as e:  # noqa: BLE001
            if "UNIQUE constraint" not in str(e):
                raise
            # runs started together (a Ray sweep) inserted the same dataset row at once: it exists now, so the
            # second attempt links this run to it
            self.client.log_inputs(self.run_id, datasets=entry)

    def log_text(self, text: str, artifact_file: str) -> None:
        self.client.log_text(self.run_id, text, artifact_file)


class MlflowCallback(pl.Callback):
    """Per-epoch training loss and learning rate, and the metrics of every validation, into a :class:`Tracker`."""

    def __init__(self, tracker: Tracker):
        self.tracker = tracker

    @staticmethod
    def _numbers(metrics: dict, prefix: str) -> dict[str, float]:
        out = {}
        for k, v in metrics.items():
            if k.startswith(prefix):
                value = float(v)
                if math.isfinite(value) or math.isnan(value):
                    out[k] = value
        return out

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        metrics = self._numbers(trainer.callback_metrics, "train/")
        metrics["epoch"] = trainer.current_epoch
        if trainer.optimizers:
            metrics["lr"] = trainer.optimizers[0].param_groups[0]["lr"]
        self.tracker.log_metrics(metrics, step=trainer.global_step)

    def on_validation_end(self, trainer, pl_module) -> None:  # after the module's epoch-end metrics
        if trainer.sanity_checking:
            return
        metrics = self._numbers(trainer.callback_metrics, "val/")
        metrics.update(getattr(pl_module, "val_metrics", {}) or {})
        self.tracker.log_metrics(metrics, step=trainer.global_step)
