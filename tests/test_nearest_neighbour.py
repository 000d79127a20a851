"""The nearest-neighbour baseline: binarisation, hand-built indexes with known neighbours (multi-hash, flat,
cosine), ties to the lower index, prediction, and save / load with its errors."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.nearest_neighbour import (
    COSINE_FILE,
    INDEX_FILE,
    META_FILE,
    HashedNeighbours,
    binarise,
    fit_medians,
    padded_bits,
)
from benchmark.errors import CheckpointError
from benchmark.labels.directions import STOP

S = STOP


def codes(*bit_strings: str) -> np.ndarray:
    """'b0 b1 ... b7' strings (bit 0 first) -> packed codes (N, 1) in the module's little bit order."""
    bits = np.array([[c == "1" for c in s] for s in bit_strings])
    return np.packbits(bits, axis=1, bitorder="little")


def labels_for(n: int) -> np.ndarray:
    return np.array([[i % 17] + [S] * 5 for i in range(n)])  # (n, 6): push i moves in direction i


def test_binarise_bit_rule_order_and_padding():
    features = np.array([[0.0, 2.0, -1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 9.0, 1.0],  # D = 10 -> 16 bits
                         [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]])
    medians = np.full(10, 0.5, dtype=np.float32)
    out = binarise(features, medians)
    assert out.shape == (2, 2) and out.dtype == np.uint8 and padded_bits(10) == 16
    assert out[0, 0] == 0b00001010  # bits 1 and 3 set (little order: bit j at position j % 8)
    assert out[0, 1] == 0b00000011  # bits 8, 9; padding bits 10..15 are 0
    assert list(out[1]) == [0xFF, 0b00000011]
    assert binarise(np.array([[0.5] * 10]), medians).tolist() == [[0, 0]]  # equal to the median -> 0
    np.testing.assert_array_equal(fit_medians(np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 9.0]])), [2.0, 3.0])
    with pytest.raises(ValueError):
        binarise(features, medians[:5])


def hand_index(nflip: int = 1) -> HashedNeighbours:
    db = codes(  # 8-bit codes; distances to the query 11000000 in the comments
        "00111100",  # 0: 6
        "11100000",  # 1: 1   <- nearest
        "00000011",  # 2: 4
        "11011100",  # 3: 3
        "01001100",  # 4: 3
    )
    return HashedNeighbours(db, labels_for(5), np.zeros(8), nhash=2, b=4, nflip=nflip)


@pytest.mark.parametrize("method", ["multihash", "flat"])
def test_known_nearest_neighbours(method):
    index = hand_index()
    d, i = index.search(codes("11000000"), k=3, method=method)
    assert i.tolist() == [[1, 3, 4]] and d.tolist() == [[1, 3, 3]]  # 3 and 4 tie at 3: lower index first


def test_multihash_and_flat_agree_and_misses_are_marked():
    index = hand_index(nflip=1)
    queries = codes("11000000", "00111110", "00000001", "11011101")  # each at distance 1 from one code
    hashed, exact = index.search(queries, 1, "multihash"), index.search(queries, 1, "flat")
    assert hashed[1].tolist() == exact[1].tolist() == [[1], [0], [2], [3]]
    assert hashed[0].tolist() == exact[0].tolist() == [[1]] * 4
    index.nflip = 0  # 10100101 hashes to (1010, 0101): no training code has either half
    d, i = index.search(codes("10100101"), k=1, method="multihash")
    assert i.tolist() == [[-1]] and d.tolist() == [[-1]]


def test_ties_go_to_the_lower_index_beyond_the_fetch_margin():
    n = 40  # more tied codes than k + TIE_MARGIN, in an order faiss has no reason to keep
    db = codes(*(["11110000"] * n))
    index = HashedNeighbours(db, labels_for(n), np.zeros(8), nhash=2, b=4, nflip=0)
    for method in ("multihash", "flat"):
        d, i = index.search(codes("11110000"), k=3, method=method)
        assert i.tolist() == [[0, 1, 2]] and d.tolist() == [[0, 0, 0]]
    dup = codes("00000000", "10000000", "01000000", "10000000")  # 1 and 3 equal, 2 also at distance 1
    index = HashedNeighbours(dup, labels_for(4), np.zeros(8), nhash=1, b=8, nflip=1)
    for method in ("multihash", "flat"):
        assert index.search(codes("11000000"), 1, method)[1].tolist() == [[1]]


def test_cosine_nearest_neighbour_on_hand_made_vectors():
    train = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, -3.0], [2.0, 0.0, 0.0]])
    index = HashedNeighbours.fit(train, labels_for(5), nhash=1, b=8)
    sim, i = index.search_cosine(np.array([[0.9, 1.1, 0.0], [5.0, 0.1, 0.0], [1.0, 0.0, 0.0]]), k=2)
    assert i[0].tolist() == [2, 1]  # (0.9, 1.1) is nearest (1, 1), then (0, 2)
    assert i[1, 0] == 0 and i[2].tolist() == [0, 4]  # 0 and 4 point the same way: the lower index first
    assert sim[2, 0] == pytest.approx(1.0) and sim[0, 0] == pytest.approx((0.9 + 1.1) / np.sqrt(2 * 2.02))


def test_predict_returns_the_nearest_training_sequence_and_falls_back_when_hashing_misses():
    rng = np.random.default_rng(0)
    train = rng.normal(size=(50, 20)).astype(np.float32)  # (50, 20) -> 24-bit codes
    labels = rng.integers(0, 18, (50, 6))
    index = HashedNeighbours.fit(train, labels, nhash=3, b=8, nflip=0)
    queries = train[[7, 3, 41]] + 1e-4  # the same codes as training pushes 7, 3, 41 (or a lower-index twin)
    for method in ("multihash", "flat", "cosine"):
        i, found = index.nearest(queries, method)
        assert found.all() and (binarise(train[i], index.medians) == binarise(queries, index.medians)).all()
        np.testing.assert_array_equal(index.predict(queries, method), labels[i])
    assert index.nearest(queries, "cosine")[0].tolist() == [7, 3, 41]
    hand = hand_index(nflip=0)  # medians 0: feature signs are the bits; 10100101 is a multi-hash miss
    miss = np.array([[1, -1, 1, -1, -1, 1, -1, 1]], dtype=np.float32)
    i, found = hand.nearest(miss, "multihash")
    assert not found[0] and i.tolist() == hand.nearest(miss, "flat")[0].tolist()
    with pytest.raises(ValueError):
        index.nearest(queries, "lsh")


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    train = rng.normal(size=(30, 13))  # D = 13 -> 16 bits
    labels = rng.integers(0, 18, (30, 6))
    index = HashedNeighbours.fit(train, labels, nhash=2, b=8, nflip=1)
    index.save(tmp_path / "nn")
    assert sorted(p.name for p in (tmp_path / "nn").iterdir()) == sorted([INDEX_FILE, COSINE_FILE, META_FILE])
    back = HashedNeighbours.load(tmp_path / "nn")
    assert (back.nhash, back.b, back.nflip, back.d_bits) == (2, 8, 1, 16)
    np.testing.assert_array_equal(back.medians, index.medians)
    np.testing.assert_array_equal(back.labels, index.labels)
    queries = rng.normal(size=(10, 13))
    for method in ("multihash", "flat", "cosine"):
        np.testing.assert_array_equal(back.predict(queries, method), index.predict(queries, method))
    HashedNeighbours.fit(train, labels, keep_features=False).save(tmp_path / "nocos")
    assert not (tmp_path / "nocos" / COSINE_FILE).exists()
    with pytest.raises(ValueError, match="keep_features"):
        HashedNeighbours.load(tmp_path / "nocos").search_cosine(queries)


def test_load_names_a_missing_or_corrupt_file(tmp_path):
    rng = np.random.default_rng(2)
    index = HashedNeighbours.fit(rng.normal(size=(20, 8)), rng.integers(0, 18, (20, 6)), nhash=1, b=8)
    index.save(tmp_path / "nn")
    with pytest.raises(CheckpointError, match=f"missing: .*nowhere.{META_FILE}"):
        HashedNeighbours.load(tmp_path / "nowhere")
    (tmp_path / "nn" / INDEX_FILE).write_bytes(b"not an index")
    with pytest.raises(CheckpointError, match=f"{INDEX_FILE} does not match"):
        HashedNeighbours.load(tmp_path / "nn")
    (tmp_path / "nn" / INDEX_FILE).unlink()
    with pytest.raises(CheckpointError, match=f"missing: .*{INDEX_FILE}"):
        HashedNeighbours.load(tmp_path / "nn")
    index.save(tmp_path / "nn")
    (tmp_path / "nn" / COSINE_FILE).unlink()
    with pytest.raises(CheckpointError, match=f"missing: .*{COSINE_FILE}"):
        HashedNeighbours.load(tmp_path / "nn")
    index.save(tmp_path / "nn")
    (tmp_path / "nn" / META_FILE).write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match=f"{META_FILE} is unreadable"):
        HashedNeighbours.load(tmp_path / "nn")


# ------------------------------------------------------------------------- the feature network's depth source


class MeanDepth:
    """A stand-in feature network: I = the mean of the depth channel of each push's image (B, 1)."""

    def to(self, device):
        return self

    def eval(self):
        return self

    def forward_features(self, batch):
        return batch["image"][:, 4].mean(dim=(1, 2))[:, None]


def test_push_features_read_the_depth_source_of_the_feature_networks_run(tiny_dataset):
    """depth=sensor: the dataset's depth; depth=predicted: its depth run's predicted-depth cache (a hand-made one
    here, 2 m everywhere), and a refusal without that run."""
    import copy

    from conftest import TINY_SIZE

    from baselines.nearest_neighbour import push_features
    from benchmark.data.format import load_manifest, load_pushes
    from benchmark.depth.predicted import PREDICTED_FORMAT, DepthRun
    from benchmark.files.atomic import write_json
    from benchmark.inputs.batch import DEPTH_CENTRE, DEPTH_MAX_M, DEPTH_SCALE
    from benchmark.inputs.cache import InputCache
    from benchmark.train.config import RunConfig

    table = load_pushes(tiny_dataset).query("split == 'test'").reset_index(drop=True)
    sensor = RunConfig(model="resnet_depth")
    sensor.input_size = TINY_SIZE
    cache = InputCache(tiny_dataset, TINY_SIZE).ensure()
    rows = [cache.image_index[p] for p in table["rgb_path"]]
    channel = (np.clip(cache.depth[rows] / 1000.0, 0, DEPTH_MAX_M) / DEPTH_MAX_M - DEPTH_CENTRE) / DEPTH_SCALE
    np.testing.assert_allclose(push_features(MeanDepth(), sensor, tiny_dataset, table)[:, 0],
                               channel.mean(axis=(1, 2)), rtol=1e-5)

    checksum = load_manifest(tiny_dataset)["checksum"]
    folder = tiny_dataset / "cache" / "predicted-depth" / "handmade" / f"{TINY_SIZE}x{TINY_SIZE}"
    folder.mkdir(parents=True, exist_ok=True)
    images = sorted(cache.image_index, key=cache.image_index.get)
    np.save(folder / "depth.npy", np.full((len(images), TINY_SIZE, TINY_SIZE), 2000, dtype=np.uint16))
    write_json(folder / "index.json", {"format": PREDICTED_FORMAT, "depth_run": "handmade",
                                       "dataset_checksum": checksum, "images": images})
    predicted = copy.deepcopy(sensor)
    predicted.depth, predicted.depth_model = "predicted", "handmade"
    run = DepthRun("handmade", checksum, tiny_dataset / "never-read.ckpt")  # the cache is built: not read
    features = push_features(MeanDepth(), predicted, tiny_dataset, table, depth_run=run)[:, 0]
    np.testing.assert_allclose(features, (2.0 / DEPTH_MAX_M - DEPTH_CENTRE) / DEPTH_SCALE, rtol=1e-6)  # -1
    with pytest.raises(CheckpointError, match="predicted depth of depth run handmade; got none"):
        push_features(MeanDepth(), predicted, tiny_dataset, table)
    with pytest.raises(CheckpointError, match="got depth run other"):
        push_features(MeanDepth(), predicted, tiny_dataset, table, depth_run=DepthRun("other", checksum, run.checkpoint))
