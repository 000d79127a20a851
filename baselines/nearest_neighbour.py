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

Nothing is registered here yet; :data:`REGISTRATION` says what to register.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from benchmark.data.format import sha256_file
from benchmark.errors import CheckpointError
from benchmark.files.atomic import atomic_path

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



# What the lead registers (with benchmark.registry.register_model). This baseline has no trainable network:
# its "training" is embedding every training push with a trained CNN-RNN of the same tower
# (`--set features_from=RUN_ID|CHECKPOINT`), `HashedNeighbours.fit(train I, train labels)` and `save(run folder)`;
# `predict` embeds the test pushes the same way, `HashedNeighbours.load(run folder).predict(test I, method)`.
# Report all three methods ("multihash", the prediction; "flat"; "cosine") and the count of not-`found`.
REGISTRATION = {
    "nearest_neighbour_alexnet": {
        "features_from": "a trained `alexnet` CnnRnn run or checkpoint (forward_features: I, D = 4096 + 4096)",
        "description": "Nearest neighbour (AlexNet): the training push whose CNN-RNN feature I is nearest, by "
        "multi-index hashing of median-thresholded binary codes (faiss IndexBinaryMultiHash)",
        "input_contract": ("rgb", "mask", "force_image"),
    },
    "nearest_neighbour_resnet": {
        "features_from": "a trained `resnet` CnnRnn run or checkpoint (I, D = 512 + 4096)",
        "description": "Nearest neighbour (ResNet-18): as nearest_neighbour_alexnet on the ResNet CNN-RNN's I",
        "input_contract": ("rgb", "mask", "force_image"),
    },
}
