"""The paper's nearest-neighbour baseline (Mottaghi et al. 2016, "Baseline methods"): embed every training and
test push with a trained CNN-RNN's feature vector I (``CnnRnn.forward_features``), and predict for a test push
the label sequence of the training push with the most similar I, found by multi-index hashing (the paper cites
Rastegari et al. 2015; we use faiss ``IndexBinaryMultiHash``).

Binary codes (:func:`binarise`). Bit j of a push's code is 1 when I_j > the median of I_j over the training
pushes (:func:`fit_medians`), else 0. The D bits are packed 8 to a byte with ``np.packbits(bitorder="little")``,
so bit j is ``(code[j // 8] >> (j % 8)) & 1``, the order faiss reads bits in; when D is not a multiple of 8 the
last byte is padded with 0 bits, equal in every code, so Hamming distances are those of the D real bits.
``d_bits = 8 * ceil(D / 8)``.

Three searches over the same training pushes, so the cost of hashing is visible:

* ``"multihash"``: faiss ``IndexBinaryMultiHash(d_bits, nhash, b)`` with ``nflip`` bit flips probed per hash
  table: map i hashes bits [i b, (i + 1) b) of the code (``nhash * b <= d_bits``); the candidates (training
  codes within ``nflip`` flips of the query in at least one map) are ranked by their full Hamming distance.
  Approximate: a query with no candidate gets no neighbour from it (index -1; :meth:`HashedNeighbours.nearest`
  then answers it by exact search and says so).
* ``"flat"``: faiss ``IndexBinaryFlat``, exhaustive Hamming search on the same codes.
* ``"cosine"``: faiss ``IndexFlatIP`` on the L2-normalised float features (no binarisation).

Ties: among training pushes at the same distance (similarity), the lower training index wins, whichever search
(faiss itself does not promise an order among ties; :func:`_search_lowest_index` enforces it).

Saved with a run (:meth:`HashedNeighbours.save`, a folder): ``neighbours.faissbin`` (the multi-hash index,
which holds the codes; ``faiss.write_index_binary``), ``neighbours_cosine.faiss`` (only when the float
features were kept) and ``neighbours.npz`` (medians, training labels, settings and the SHA-256 of the index
files), each written atomically, the .npz last. :meth:`HashedNeighbours.load` raises
:class:`~benchmark.errors.CheckpointError` naming a missing, unreadable or mismatched file.

Registered (:class:`NearestNeighbour`, a rule-kind entry: fitted, not trained) as ``nearest_neighbour_alexnet``
and ``nearest_neighbour_resnet``. The features come from a trained CNN-RNN of the same tower (``alexnet`` /
``resnet``): ``--set features_from=RUN_ID|CHECKPOINT``, or by default the latest FINISHED run of that model on
the same dataset (checksum), ``held_out`` and seed in the tracking store (:meth:`NearestNeighbour.prepare`,
before the MLflow run exists; it says which run it picked, or how to train one; a store with networks of other
seeds only is refused, naming them: a row of seed S reads the network of seed S). Fitting embeds every training
push with that network's ``forward_features`` on the inputs its run trained on (its input size and force blob, and for a network that reads depth the depth source its run read:
with ``depth=predicted`` the predicted depth of its ``depth_model``, whose checkpoint :meth:`prepare` records as
``features_depth_from``; no mirroring, eval mode, no gradient), then medians, codes and the indexes; the test split is predicted by multi-index hashing (the run's headline metrics), and by exact
Hamming search and cosine similarity too (logged as ``test_flat/*`` and ``test_cosine/*``). The fitted index
is saved in the run's ``model/`` folder (artifact ``model/``) with ``neighbours.json`` naming the feature
checkpoint and its SHA-256; ``forscene-bench predict --checkpoint runs/<id>/model`` reloads both.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from benchmark.data.format import labels_of, load_manifest, sha256_file
from benchmark.depth.predicted import DepthRun, load_depth_model
from benchmark.errors import CheckpointError, ConfigError, ForSceneError
from benchmark.files.atomic import atomic_path, write_json
from benchmark.inputs.batch import make_model_inputs
from benchmark.inputs.cache import InputCache
from benchmark.inputs.datamodule import PushSplit
from benchmark.registry import register_rule
from benchmark.train.recipe import load_checkpoint, needs_depth

METHODS = ("multihash", "flat", "cosine")
INDEX_FILE = "neighbours.faissbin"  # the IndexBinaryMultiHash (codes included)
COSINE_FILE = "neighbours_cosine.faiss"  # the IndexFlatIP on normalised float features (optional)
META_FILE = "neighbours.npz"  # medians, training labels, settings, checksums of the two files above
FORMAT_VERSION = 1
TIE_MARGIN = 16  # extra neighbours fetched beyond k to see ties at the k-th distance (more fetched if needed)
DEFAULT_NFLIP = 0  # bit flips probed per table: with tables covering the code, 0 gave recall@1 1.0 at 21x (speed/bench_nn.py, 512 bits)
DEFAULT_BITS_PER_TABLE = 16  # b: bits hashed per table (Norouzi et al.'s MIH: about log2 of the database size)


# ----------------------------------------------------------------------------------------- binary codes


def fit_medians(train_features: np.ndarray) -> np.ndarray:
    """Per-dimension medians of the training features (N, D) -> (D,) float32."""
    f = np.asarray(train_features, dtype=np.float32)
    if f.ndim != 2 or len(f) == 0:
        raise ValueError(f"training features must be a non-empty (N, D) array, got shape {f.shape}")
    return np.median(f, axis=0).astype(np.float32)


def binarise(features: np.ndarray, medians: np.ndarray) -> np.ndarray:
    """Features (N, D) -> packed codes (N, ceil(D / 8)) uint8: bit j = features[:, j] > medians[j].

    Little bit order (bit j in byte j // 8 at position j % 8, as faiss reads it); padding bits are 0.
    """
    f = np.asarray(features, dtype=np.float32)
    m = np.asarray(medians, dtype=np.float32)
    if f.ndim != 2 or m.shape != (f.shape[1],):
        raise ValueError(f"features {f.shape} and medians {m.shape} do not fit: want (N, D) and (D,)")
    return np.packbits(f > m, axis=1, bitorder="little")  # (N, ceil(D/8)); packbits pads with 0 bits


def padded_bits(feature_dim: int) -> int:
    """d_bits: D rounded up to a multiple of 8."""
    return 8 * math.ceil(feature_dim / 8)


def normalise(features: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (zero rows stay zero): (N, D) float32, C-contiguous for faiss."""
    f = np.ascontiguousarray(features, dtype=np.float32)
    norm = np.linalg.norm(f, axis=1, keepdims=True)
    return np.ascontiguousarray(f / np.where(norm > 0, norm, 1.0), dtype=np.float32)


# ----------------------------------------------------------------------------------------------- search


def _order_rows(scores: np.ndarray, indices: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the k best (lowest score, then lowest index); missing entries (index -1) last."""
    missing = indices < 0
    order = np.lexsort((np.where(missing, np.iinfo(np.int64).max, indices), scores, missing), axis=-1)[:, :k]
    return np.take_along_axis(scores, order, 1), np.take_along_axis(indices, order, 1)


def _search_lowest_index(index, queries: np.ndarray, k: int, ntotal: int, larger_is_closer: bool = False):
    """faiss ``index.search`` with ties broken to the lower index: (scores (Q, k), indices (Q, k) int64).

    Fetches k + TIE_MARGIN neighbours; a query whose last fetched neighbour still ties the k-th is searched
    again with 4 times as many (up to all ``ntotal``), so no tie is cut off. Missing slots: index -1.
    """
    sign = -1 if larger_is_closer else 1  # rank by sign * score, lowest first
    q = len(queries)
    out_s = np.empty((q, k), dtype=np.float64)
    out_i = np.full((q, k), -1, dtype=np.int64)
    todo = np.arange(q)
    fetch = min(ntotal, k + TIE_MARGIN)
    while len(todo):
        s, i = index.search(queries[todo], fetch)  # (n, fetch) each
        s, i = sign * s.astype(np.float64), i.astype(np.int64)
        if fetch < k:  # fewer training items than k: pad the missing slots
            s = np.pad(s, ((0, 0), (0, k - fetch)), constant_values=np.inf)
            i = np.pad(i, ((0, 0), (0, k - fetch)), constant_values=-1)
        out_s[todo], out_i[todo] = _order_rows(s, i, k)
        cut = (fetch < ntotal) & (i[:, -1] >= 0) & (s[:, -1] == s[:, k - 1])  # a tie may go on beyond `fetch`
        todo, fetch = todo[cut], min(ntotal, 4 * fetch)
    return sign * out_s, out_i


class HashedNeighbours:
    """Nearest training push by multi-index hashing, exact Hamming search or cosine similarity.

    ``codes`` (N, d_bits / 8) uint8 from :func:`binarise`; ``labels`` (N, T) int64 label sequences;
    ``medians`` (D,) from :func:`fit_medians`; ``features`` (N, D) float (optional: needed for "cosine").
    """

    def __init__(self, codes: np.ndarray, labels: np.ndarray, medians: np.ndarray, nhash: int | None = None,
                 b: int | None = None, nflip: int = DEFAULT_NFLIP, features: np.ndarray | None = None):
        import faiss

        self.medians = np.asarray(medians, dtype=np.float32)  # (D,)
        self.labels = np.asarray(labels, dtype=np.int64)  # (N, T)
        codes = np.ascontiguousarray(codes, dtype=np.uint8)  # (N, d_bits / 8)
        self.d_bits = padded_bits(len(self.medians))
        if codes.shape != (len(self.labels), self.d_bits // 8):
            raise ValueError(f"codes {codes.shape} do not fit {len(self.labels)} labels of {self.d_bits}-bit codes")
        self.b = min(DEFAULT_BITS_PER_TABLE, self.d_bits) if b is None else int(b)
        self.nhash = self.d_bits // self.b if nhash is None else int(nhash)  # default: tables cover the code
        if self.nhash * self.b > self.d_bits or self.nhash < 1 or self.b < 1:
            raise ValueError(f"nhash * b = {self.nhash} * {self.b} must be in 1 .. d_bits = {self.d_bits}")
        self.multihash = faiss.IndexBinaryMultiHash(self.d_bits, self.nhash, self.b)
        self.multihash.add(codes)
        self.nflip = nflip
        self.flat = faiss.IndexBinaryFlat(self.d_bits)
        self.flat.add(codes)
        self.cosine = None
        if features is not None:
            f = normalise(features)  # (N, D)
            if f.shape != (len(self.labels), len(self.medians)):
                raise ValueError(f"features {f.shape} do not fit {len(self.labels)} pushes of {len(self.medians)} dims")
            self.cosine = faiss.IndexFlatIP(f.shape[1])
            self.cosine.add(f)

    @classmethod
    def fit(cls, train_features: np.ndarray, train_labels: np.ndarray, nhash: int | None = None,
            b: int | None = None, nflip: int = DEFAULT_NFLIP, keep_features: bool = True) -> HashedNeighbours:
        """Medians, codes and the three indexes from training features (N, D) and label sequences (N, T).

        ``keep_features=False`` skips the cosine index (it holds N x D float32: 8192 floats per push for
        AlexNet towers).
        """
        medians = fit_medians(train_features)
        codes = binarise(train_features, medians)
        return cls(codes, train_labels, medians, nhash, b, nflip, train_features if keep_features else None)

    @property
    def nflip(self) -> int:
        return int(self.multihash.nflip)

    @nflip.setter
    def nflip(self, value: int) -> None:
        self.multihash.nflip = int(value)

    def __len__(self) -> int:
        return len(self.labels)

    def search(self, query_codes: np.ndarray, k: int = 1, method: str = "multihash"):
        """Packed query codes (Q, d_bits / 8) -> Hamming distances (Q, k) int64 and training indices (Q, k).

        ``method``: "multihash" or "flat". Ties go to the lower index; slots with no candidate: -1, -1.
        """
        if method not in ("multihash", "flat"):
            raise ValueError(f"binary search method must be 'multihash' or 'flat', got {method!r}")
        q = np.ascontiguousarray(query_codes, dtype=np.uint8)
        if q.ndim != 2 or q.shape[1] != self.d_bits // 8:
            raise ValueError(f"query codes must be (Q, {self.d_bits // 8}) uint8, got {q.shape}")
        index = self.multihash if method == "multihash" else self.flat
        d, i = _search_lowest_index(index, q, k, len(self))
        return np.where(i >= 0, d, -1).astype(np.int64), i

    def search_cosine(self, query_features: np.ndarray, k: int = 1):
        """Float query features (Q, D) -> cosine similarities (Q, k) float32 and training indices (Q, k)."""
        if self.cosine is None:
            raise ValueError("no cosine index: fit with keep_features=True (or load a run saved with it)")
        s, i = _search_lowest_index(self.cosine, normalise(query_features), k, len(self), larger_is_closer=True)
        return s.astype(np.float32), i

    def nearest(self, query_features: np.ndarray, method: str = "multihash"):
        """The nearest training push of each query (Q, D): (indices (Q,) int64, found (Q,) bool).

        ``found`` is False where multi-index hashing gave no candidate; those queries get the exact search's
        neighbour. For "flat" and "cosine" it is all True.
        """
        if method not in METHODS:
            raise ValueError(f"unknown nearest-neighbour method {method!r}; choose from {METHODS}")
        if method == "cosine":
            _, i = self.search_cosine(query_features)
            return i[:, 0], np.ones(len(i), dtype=bool)
        codes = binarise(query_features, self.medians)  # (Q, d_bits / 8)
        _, i = self.search(codes, 1, method)
        i = i[:, 0]
        found = i >= 0
        if not found.all():
            i[~found] = self.search(codes[~found], 1, "flat")[1][:, 0]
        return i, found

    def predict(self, query_features: np.ndarray, method: str = "multihash") -> np.ndarray:
        """Label sequences (Q, T) int64: those of the nearest training pushes (:meth:`nearest`)."""
        return self.labels[self.nearest(query_features, method)[0]]

    # ------------------------------------------------------------------------------------- save / load

    def save(self, folder: str | Path) -> Path:
        """Write the fitted index into ``folder`` (created if needed); returns the folder."""
        import faiss

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(folder / INDEX_FILE) as tmp:
            faiss.write_index_binary(self.multihash, str(tmp))
        digests = {"index_sha256": sha256_file(folder / INDEX_FILE)}
        if self.cosine is not None:
            with atomic_path(folder / COSINE_FILE) as tmp:
                faiss.write_index(self.cosine, str(tmp))
            digests["cosine_sha256"] = sha256_file(folder / COSINE_FILE)
        with atomic_path(folder / META_FILE) as tmp:  # tmp ends in .npz, so np.savez keeps its name
            np.savez(
                tmp, format_version=FORMAT_VERSION, medians=self.medians, labels=self.labels,
                nhash=self.nhash, b=self.b, nflip=self.nflip, **digests,
            )
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> HashedNeighbours:
        """Read what :meth:`save` wrote; :class:`CheckpointError` names a missing, unreadable or mismatched file."""
        import faiss

        folder = Path(folder)
        meta_path, index_path = folder / META_FILE, folder / INDEX_FILE
        for path in (meta_path, index_path):
            if not path.is_file():
                raise CheckpointError(f"nearest-neighbour index file missing: {path}")
        try:
            with np.load(meta_path, allow_pickle=False) as npz:
                meta = {key: npz[key] for key in npz.files}
            version = int(meta["format_version"])
            medians, labels = meta["medians"], meta["labels"]
            nhash, b, nflip = int(meta["nhash"]), int(meta["b"]), int(meta["nflip"])
            index_sha = str(meta["index_sha256"])
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as err:
            raise CheckpointError(f"nearest-neighbour metadata {meta_path} is unreadable or incomplete: {err}") from err
        if version != FORMAT_VERSION:
            raise CheckpointError(f"{meta_path}: format version {version}, this code reads {FORMAT_VERSION}")
        if sha256_file(index_path) != index_sha:
            raise CheckpointError(f"{index_path} does not match {meta_path} (checksum differs): corrupt or replaced")
        try:
            multihash = faiss.read_index_binary(str(index_path))
            storage = faiss.downcast_IndexBinary(multihash.storage)
            codes = storage.reconstruct_n(0, storage.ntotal)  # (N, d_bits / 8)
        except (RuntimeError, AttributeError) as err:
            raise CheckpointError(f"could not read the multi-hash index {index_path}: {err}") from err
        features = None
        if "cosine_sha256" in meta:
            cosine_path = folder / COSINE_FILE
            if not cosine_path.is_file():
                raise CheckpointError(f"nearest-neighbour index file missing: {cosine_path}")
            if sha256_file(cosine_path) != str(meta["cosine_sha256"]):
                raise CheckpointError(f"{cosine_path} does not match {meta_path} (checksum differs): corrupt or replaced")
            try:
                cosine = faiss.read_index(str(cosine_path))
                features = cosine.reconstruct_n(0, cosine.ntotal)  # (N, D), already normalised
            except RuntimeError as err:
                raise CheckpointError(f"could not read the cosine index {cosine_path}: {err}") from err
        try:
            return cls(codes, labels, medians, nhash, b, nflip, features)
        except ValueError as err:
            raise CheckpointError(f"the index in {folder} is inconsistent: {err}") from err


# ------------------------------------------------------------------------------ the registered baseline

FEATURES_FILE = "neighbours.json"  # what the index was fitted on: the feature checkpoint, its SHA-256, settings
EMBED_BATCH = 256  # pushes per forward_features call when embedding a split


def push_features(model, config, data_dir, table, batch_size: int = EMBED_BATCH, depth_run=None) -> np.ndarray:
    """I of every push of ``table`` (N, D) float32, in table order: ``model.forward_features`` (eval mode, no
    gradient) on the inputs of ``config`` (the run config the network was trained with: input size, depth
    channel and its source, force blob), read through the dataset's input cache; never mirrored. On the GPU when
    there is one.

    A network that reads depth reads it from the source its run trained on: ``depth=sensor`` the dataset's depth,
    ``depth=predicted`` the predicted-depth cache of its ``depth_model`` (``depth_run``, a
    ``benchmark.depth.predicted.DepthRun`` of that run; CheckpointError when it is not given or is another run)."""
    import torch

    depth = needs_depth(config.model)
    cache = InputCache(data_dir, config.size).ensure()
    if depth and config.depth == "predicted":  # the depth its run read, not the sensor's
        from benchmark.depth.predicted import with_predicted_depth

        if depth_run is None or str(depth_run.run_id) != str(config.depth_model):
            got = "none" if depth_run is None else f"depth run {depth_run.run_id}"
            raise CheckpointError(f"the {config.model} feature network was trained on the predicted depth of depth run "
                                  f"{config.depth_model}; got {got} (NearestNeighbour.prepare resolves it)")
        cache = with_predicted_depth(cache, depth_run, data_dir)
    split = PushSplit(table, cache, depth)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    model = model.to(device).eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(split), batch_size):
            raw = split.__getitems__(list(range(start, min(start + batch_size, len(split)))))
            raw = {k: v.to(device) for k, v in raw.items()}
            inputs = make_model_inputs(raw, depth, config.force_sigma_min_px)
            out.append(model.forward_features(inputs).float().cpu().numpy())  # (B, D)
    if not out:
        raise ValueError("no pushes to embed")
    return np.concatenate(out)  # (N, D)


def _log(message: str) -> None:
    import sys

    print(f"[forscene-bench] {message}", file=sys.stderr, flush=True)


def _reads_predicted_depth(config) -> bool:
    """Whether the network of run config ``config`` reads depth and was trained on a depth run's predictions."""

    return needs_depth(config.model) and config.depth == "predicted"


def _run_dir(run) -> Path | None:
    folder = run.data.tags.get("forscene.run_dir")
    return Path(folder) if folder else None


def _checksum_of(data) -> str | None:
    """The checksum of the dataset folder ``data`` (a checkpoint's config.data), None if it cannot be read."""

    try:
        return load_manifest(data)["checksum"] if data else None
    except (ForSceneError, OSError):
        return None


class NearestNeighbour:
    """The nearest-neighbour baseline as a rule-kind entry (``fit(train_table)``, ``predict(table)``,
    ``state()``), with the hooks ``forscene-bench run`` looks for: :meth:`prepare` (resolve ``features_from``
    before the run exists), :meth:`alternatives` (the exact and cosine searches), :meth:`save`; and
    :meth:`load` for ``forscene-bench predict``.

    ``features_from``: a checkpoint path (what :meth:`fit` loads; :meth:`prepare` turns a run id, or nothing,
    into one); ``features_run``: the run it came from (filled by :meth:`prepare`, for the record);
    ``features_depth_from``: when that network reads depth and was trained with ``depth=predicted``, the
    ``depth.ckpt`` of its ``depth_model`` (filled by :meth:`prepare`): the pushes are embedded on that run's
    predicted depth, as the network was trained (a sensor-depth network reads the dataset's depth); ``nhash``,
    ``b``, ``nflip``: the multi-hash index (defaults: tables of ``DEFAULT_BITS_PER_TABLE`` bits covering the
    code, ``DEFAULT_NFLIP`` flips); ``keep_features``: also build the cosine index; ``batch_size``: pushes per
    embedding batch. ``seed`` only steers the default choice of feature run (a run of the same seed).
    """

    needs_data_dir = True
    feature_model = "alexnet"  # the registered CNN-RNN whose I this searches (set per registered name)
    name = "nearest_neighbour_alexnet"

    def __init__(self, seed: int = 0, data_dir: str | None = None, features_from: str | None = None,
                 features_run: str | None = None, nhash: int | None = None, b: int | None = None,
                 nflip: int = DEFAULT_NFLIP, keep_features: bool = True, batch_size: int = EMBED_BATCH,
                 features_depth_from: str | None = None):
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.seed, self.data_dir = seed, data_dir
        self.features_from, self.features_run = features_from, features_run
        self.features_depth_from = features_depth_from
        self.features_depth_sha256: str | None = None
        self.nhash, self.b, self.nflip = nhash, b, int(nflip)
        self.keep_features, self.batch_size = bool(keep_features), int(batch_size)
        self.index: HashedNeighbours | None = None
        self.features_sha256: str | None = None
        self.feature_dim: int | None = None
        self.multihash_misses: int | None = None  # test queries multi-index hashing found no candidate for
        self._model = self._config = self._depth_run = None
        self._embedded: tuple[tuple, np.ndarray] | None = None  # (push ids, features) of the last table embedded

    # -- resolving features_from (before the MLflow run exists)
    @classmethod
    def prepare(cls, config, tracker, manifest) -> dict:
        """``config.model_kwargs`` with ``features_from`` resolved to the best checkpoint of a finished
        ``feature_model`` run on this dataset, and ``features_run`` set; a CheckpointError naming the value if
        there is none, or it is another tower, another dataset or another ``held_out``."""

        kwargs = dict(config.model_kwargs)
        source, checksum = kwargs.get("features_from"), manifest["checksum"]
        if source is None:
            run = cls._latest_run(tracker, checksum, config)
            checkpoint = _run_dir(run) / "checkpoints" / "best.ckpt"
            name = f"the latest {cls.feature_model} run {run.info.run_id}"
        elif Path(str(source)).is_file():
            checkpoint = Path(str(source))
            run = cls._run_of_checkpoint(tracker, checkpoint)
            name = f"features_from={source}"
        else:
            name = f"features_from={source}"
            try:
                run = tracker.get_run(str(source))
            except Exception:  # noqa: BLE001 - MLflow raises its own types for an unknown id
                raise CheckpointError(f"{name}: neither a checkpoint file nor a run in {tracker.uri} (train one: "
                                      f"forscene-bench run --model {cls.feature_model})") from None
            if run.info.status != "FINISHED":
                raise CheckpointError(f"{name}: the run is {run.info.status}, not FINISHED")
            folder = _run_dir(run)
            checkpoint = folder / "checkpoints" / "best.ckpt" if folder else None
            if checkpoint is None or not checkpoint.is_file():
                raise CheckpointError(f"{name}: the run's checkpoint {checkpoint} is missing")
        model = run.data.tags.get("forscene.model") if run is not None else None
        if model is not None and model != cls.feature_model:  # refused before the checkpoint is read
            raise CheckpointError(f"{name}: a run of {model!r}; {cls.name} searches the features of "
                                  f"{cls.feature_model!r} (the same tower): pass a {cls.feature_model} run")
        _, fconfig = load_checkpoint(checkpoint)  # CheckpointError for an unreadable file
        if fconfig.model != cls.feature_model:
            raise CheckpointError(f"{name}: a checkpoint of {fconfig.model!r}; {cls.name} searches the features "
                                  f"of {cls.feature_model!r} (the same tower): pass a {cls.feature_model} run")
        trained_on = run.data.tags.get("dataset.checksum") if run is not None else _checksum_of(fconfig.data)
        if trained_on is None:
            raise CheckpointError(f"{name}: cannot tell which dataset it was trained on (not a run in {tracker.uri}, "
                                  f"and its dataset {fconfig.data} cannot be read); pass its run id")
        if trained_on != checksum:
            raise CheckpointError(f"{name}: trained on another dataset (checksum {trained_on[:12]}, this run's is "
                                  f"{checksum[:12]}); train {cls.feature_model} on this dataset first")
        if fconfig.held_out != config.held_out:
            raise CheckpointError(f"{name}: trained with held_out={fconfig.held_out}, this run has held_out="
                                  f"{config.held_out}: its features would not match the pushes held out here")
        run_id = run.info.run_id if run is not None else None
        what = f"run {run_id}" if run_id else "checkpoint"
        _log(f"{cls.name}: features I from {cls.feature_model} {what} (profile {fconfig.profile}, seed "
             f"{fconfig.seed}): {checkpoint}")
        out = {**kwargs, "features_from": str(checkpoint.resolve()), "features_run": run_id}
        if _reads_predicted_depth(fconfig):  # embed on the depth its run read: that depth run's predictions
            if kwargs.get("features_depth_from") is None:
                from benchmark.depth.predicted import resolve_depth_run

                if fconfig.depth_model is None:
                    raise CheckpointError(f"{name}: trained with depth=predicted but its config names no depth_model")
                try:  # gone, unfinished or another dataset's: refused before the run exists
                    depth_run = resolve_depth_run(tracker.uri, checksum, fconfig.depth_model)
                except ConfigError as e:
                    raise ConfigError(f"{name}: its network read the predicted depth of depth run "
                                      f"{fconfig.depth_model}: {e}") from None
                out["features_depth_from"] = str(depth_run.checkpoint.resolve())
            _log(f"{cls.name}: its {cls.feature_model} read predicted depth: embedding with depth run "
                 f"{fconfig.depth_model}'s ({out['features_depth_from']})")
        elif kwargs.get("features_depth_from") is not None:
            reads = f"depth={fconfig.depth}" if needs_depth(fconfig.model) else "it reads no depth"
            raise CheckpointError(f"features_depth_from: {name} was not trained on predicted depth ({reads})")
        return out

    @classmethod
    def _latest_run(cls, tracker, checksum: str, config):
        query = (f"tags.`forscene.model` = '{cls.feature_model}' and tags.`dataset.checksum` = '{checksum}' "
                 "and attributes.status = 'FINISHED'")
        runs = tracker.client.search_runs([tracker.experiment_id], filter_string=query,
                                          order_by=["attributes.start_time DESC"], max_results=500)
        runs = [r for r in runs if r.data.params.get("held_out", "None") == str(config.held_out)
                and _run_dir(r) is not None and (_run_dir(r) / "checkpoints" / "best.ckpt").is_file()]
        if not runs:
            data = f" --data {config.data}" if config.data else ""
            held = f" --set held_out={config.held_out}" if config.held_out else ""
            raise CheckpointError(
                f"{cls.name} needs a trained {cls.feature_model!r} on this dataset (checksum {checksum[:12]}"
                f"{', held_out ' + config.held_out if config.held_out else ''}) and {tracker.uri} has no finished "
                f"one: train one first: forscene-bench run --model {cls.feature_model}{data}{held} "
                "(or pass --set features_from=RUN_ID|CHECKPOINT)")
        same_seed = [r for r in runs if r.data.tags.get("seed") == str(config.seed)]
        if not same_seed:  # another seed's network would pair this row's seed with another initialisation
            seeds = sorted({str(r.data.tags.get("seed")) for r in runs})
            raise CheckpointError(
                f"{cls.name} seed {config.seed} reads a {cls.feature_model!r} of the same seed, and {tracker.uri} has "
                f"finished ones of seed {', '.join(seeds)} only on this dataset: train one (forscene-bench run --model "
                f"{cls.feature_model} --seed {config.seed}), run this at --seed {seeds[0]}, or name one "
                f"with --set features_from=RUN_ID|CHECKPOINT (e.g. {runs[0].info.run_id})")
        return same_seed[0]

    @staticmethod
    def _run_of_checkpoint(tracker, checkpoint: Path):
        """The tracked run whose folder holds ``checkpoint`` (``<run_dir>/checkpoints/X.ckpt``), or None."""
        folder = checkpoint.resolve().parent.parent
        try:
            run = tracker.get_run(folder.name)
        except Exception:  # noqa: BLE001 - not a run of this store
            return None
        tagged = _run_dir(run)
        return run if tagged is not None and tagged.resolve() == folder else None

    # -- fit and predict
    def _feature_network(self):
        if self._model is None:
            if self.features_from is None or not Path(str(self.features_from)).is_file():
                raise CheckpointError(f"{self.name}: features_from={self.features_from!r} is not a checkpoint file "
                                      "(`forscene-bench run` resolves a run id with NearestNeighbour.prepare)")
            model, config = load_checkpoint(self.features_from)
            if config.model != self.feature_model:
                raise CheckpointError(f"{self.features_from}: a checkpoint of {config.model!r}; {self.name} needs "
                                      f"{self.feature_model!r}")
            self._depth_run = self._features_depth_run(config)
            self._model, self._config = model, config
            self.features_sha256 = sha256_file(self.features_from)
        return self._model, self._config

    def _features_depth_run(self, config):
        """The DepthRun whose predictions the feature network read (``depth=predicted``), else None;
        CheckpointError when ``features_depth_from`` is missing, is not that run's, or is given for a network
        that did not read predicted depth."""
        if not _reads_predicted_depth(config):
            if self.features_depth_from is not None:
                raise CheckpointError(f"{self.name}: features_depth_from={self.features_depth_from} but the feature "
                                      f"network {self.features_from} was not trained on predicted depth")
            return None

        if self.features_depth_from is None:
            raise CheckpointError(f"{self.name}: the feature network {self.features_from} was trained on the predicted "
                                  f"depth of depth run {config.depth_model}; pass features_depth_from=<that run's "
                                  "depth.ckpt> (`forscene-bench run` resolves it with NearestNeighbour.prepare)")
        depth_model = load_depth_model(config.depth_model, self.features_depth_from)  # missing / another run's
        checksum = load_manifest(self.data_dir)["checksum"]
        if depth_model.dataset_checksum is not None and depth_model.dataset_checksum != checksum:
            raise CheckpointError(f"{self.features_depth_from}: the depth network was trained on another dataset "
                                  f"(checksum {depth_model.dataset_checksum[:12]}, {self.data_dir} is {checksum[:12]})")
        self.features_depth_sha256 = sha256_file(self.features_depth_from)
        return DepthRun(str(config.depth_model), checksum, Path(self.features_depth_from))

    def embed(self, table) -> np.ndarray:
        """I (N, D) of the pushes of ``table`` (:func:`push_features` with the feature network)."""
        model, config = self._feature_network()
        return push_features(model, config, self.data_dir, table, self.batch_size, self._depth_run)

    def fit(self, train) -> NearestNeighbour:
        features = self.embed(train)  # (N, D)
        self.feature_dim = int(features.shape[1])
        self.index = HashedNeighbours.fit(features, labels_of(train), self.nhash, self.b, self.nflip,
                                          self.keep_features)
        return self

    def _features_of(self, table) -> np.ndarray:
        ids = tuple(table["push_id"])
        if self._embedded is None or self._embedded[0] != ids:  # embedded once per table, for every method
            self._embedded = (ids, self.embed(table))
        return self._embedded[1]

    def predict(self, table, method: str = "multihash") -> np.ndarray:
        """(N, 6) int64: the label sequence of each push's nearest training push by ``method``."""
        i, found = self.index.nearest(self._features_of(table), method)
        if method == "multihash":
            self.multihash_misses = int((~found).sum())
        return self.index.labels[i]

    def alternatives(self, table) -> dict[str, np.ndarray]:
        """The other searches on the same pushes: ``{"flat": (N, 6), "cosine": (N, 6)}`` (cosine if kept)."""
        methods = ["flat"] + (["cosine"] if self.index.cosine is not None else [])
        return {m: self.predict(table, m) for m in methods}

    def state(self) -> dict:
        index = self.index
        return {
            "features_from": str(self.features_from), "features_run": self.features_run,
            "features_sha256": self.features_sha256, "feature_model": self.feature_model,
            "features_depth_from": None if self.features_depth_from is None else str(self.features_depth_from),
            "features_depth_sha256": self.features_depth_sha256,
            "feature_dim": self.feature_dim, "binarisation": "bit j = I_j > median of I_j over the training pushes",
            "d_bits": index.d_bits, "nhash": index.nhash, "b": index.b, "nflip": index.nflip,
            "n_train": len(index), "cosine": index.cosine is not None, "test_multihash_misses": self.multihash_misses,
        }

    # -- saved with the run, reloaded by `forscene-bench predict`
    def save(self, folder) -> list[Path]:
        """The index files and ``neighbours.json`` (:meth:`state` and the model name) into ``folder``; the
        paths written."""

        folder = self.index.save(folder)
        written = [folder / INDEX_FILE] + ([folder / COSINE_FILE] if self.index.cosine is not None else [])
        return [*written, folder / META_FILE, write_json(folder / FEATURES_FILE, {"model": self.name, **self.state()})]

    @classmethod
    def load(cls, folder):
        """(predictor, the feature network's run config) of a saved run's ``model/`` folder: its index and the
        feature checkpoint named in ``neighbours.json``, checked against the recorded SHA-256."""
        import json

        folder = Path(folder)
        path = folder / FEATURES_FILE
        try:
            info = json.loads(path.read_text())
            checkpoint, digest = Path(info["features_from"]), str(info["features_sha256"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CheckpointError(f"{path}: missing or unreadable ({type(e).__name__}: {e})") from None
        index = HashedNeighbours.load(folder)
        if not checkpoint.is_file():
            raise CheckpointError(f"{path}: its feature checkpoint {checkpoint} is gone")
        if sha256_file(checkpoint) != digest:
            raise CheckpointError(f"{checkpoint} has changed since {path} was written (SHA-256 differs)")
        model, config = load_checkpoint(checkpoint)
        predictor = NeighbourPredictor(cls.name, model, index)
        depth = info.get("features_depth_from")
        if depth is not None:  # the feature network read predicted depth: `predict` runs this depth network
            depth = Path(depth)
            if not depth.is_file():
                raise CheckpointError(f"{path}: the depth checkpoint of its feature network, {depth}, is gone")
            if sha256_file(depth) != str(info.get("features_depth_sha256")):
                raise CheckpointError(f"{depth} has changed since {path} was written (SHA-256 differs)")
            predictor.depth_checkpoint = depth
        return predictor, config


class NeighbourPredictor:
    """A saved nearest-neighbour run, loaded for ``forscene-bench predict``: ``predict(model batch) -> (B, 6)``
    int64 labels of the nearest training push by multi-index hashing on the feature network's I."""

    def __init__(self, name: str, model, index: HashedNeighbours):
        self.name, self.model, self.index = name, model.eval(), index
        self.depth_checkpoint: Path | None = None  # the feature network's depth run's (depth=predicted), if any

    def predict(self, batch):
        import torch

        with torch.no_grad():
            features = self.model.forward_features(batch).float().cpu().numpy()  # (B, D)
        return torch.from_numpy(self.index.predict(features, "multihash"))


def _registered(name: str, feature_model: str) -> type:
    """The :class:`NearestNeighbour` of one registered name (its feature model fixed)."""
    return type(f"NearestNeighbour_{feature_model}", (NearestNeighbour,),
                {"name": name, "feature_model": feature_model, "__module__": __name__})


register_rule("nearest_neighbour_alexnet", _registered("nearest_neighbour_alexnet", "alexnet"),
              "Nearest neighbour (AlexNet): the training push whose CNN-RNN feature I (a trained `alexnet`: "
              "--set features_from=RUN_ID|CHECKPOINT) is nearest, by multi-index hashing of median-thresholded "
              "binary codes (faiss IndexBinaryMultiHash)",
              reads="the images, through a trained alexnet's I")
register_rule("nearest_neighbour_resnet", _registered("nearest_neighbour_resnet", "resnet"),
              "Nearest neighbour (ResNet-18): as nearest_neighbour_alexnet on a trained `resnet`'s I",
              reads="the images, through a trained resnet's I")
